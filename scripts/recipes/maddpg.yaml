# MADDPG recipe of scripts/reproduce_paper.py, merged over sb3_cacc/configs/maddpg.yaml: the
# paper's baseline, trained from scratch (no warm start) on the delayed env without the action
# buffer in the observation and without the filter, with the package's MADDPG defaults (the
# fixes of the from-scratch recipe that apply to it). The script sets scenario, size, seed,
# timesteps, eval_freq and buffer_size.
n_platoons: 8
eval_episodes: 10
checkpoint_freq: 20000
final_eval_episodes: 0
