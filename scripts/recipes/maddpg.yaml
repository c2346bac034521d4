# MADDPG recipe of scripts/reproduce_paper.py, merged over sb3_cacc/configs/maddpg.yaml: the
# paper's baseline, trained from scratch (no warm start) on the delayed env without the action
# buffer in the observation and without the filter. The script sets scenario, size, seed,
# timesteps, eval_freq (timesteps / 5) and buffer_size.
n_platoons: 8
eval_episodes: 10
checkpoint_freq: 0
env:
  overrides:
    collision_cost_to_go: true
learner:
  learning_starts: 2000
  batch_size: 128
