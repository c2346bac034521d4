# DAMARL recipe of scripts/reproduce_paper.py, merged over sb3_cacc/configs/damarl.yaml: the
# package's from-scratch defaults (no warm start, no teacher). The script sets scenario, size,
# seed, timesteps, eval_freq and buffer_size.
n_platoons: 8                     # the update ratio of the published page's runs: 2 gradient steps per
learner:                          # VecEnv step of 8 platoons (1 per 4 platoon steps); the package default
  gradient_steps: 2               # is 3 per 16 since 2026-12-17 (docs/experiments.md, E8)
eval_episodes: 10
checkpoint_freq: 20000            # resumable every 20k platoon steps
final_eval_episodes: 0            # the script evaluates on its own held-out seeds
