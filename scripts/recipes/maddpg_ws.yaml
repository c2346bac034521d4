# MADDPG with DAMARL's warm start, for a like-for-like comparison (not in the paper): the same
# demonstrations / cloning / teacher-regularised recipe as scripts/recipes/damarl_ws.yaml, with a
# teacher that can act on MADDPG's observation (no queued commands: the linear law plus k_v,
# gains from scripts/teacher_gains_unaware.yaml). Merged over sb3_cacc/configs/maddpg.yaml.
algo: maddpg
n_platoons: 8
eval_episodes: 10
checkpoint_freq: 0
env:
  overrides:
    collision_cost_to_go: true
learner:
  learning_starts: 0
  batch_size: 128
  # the learner these models were trained with (before the from-scratch defaults)
  learning_rate: 5.0e-4
  critic_learning_rate: 2.5e-4
  gradient_steps: -1
  n_steps: 1
  reward_scale: 1.0
  actor_reg: 0.0
warm_start:
  controller: predictive
  steps: 10000
  noise_std: 0.1
  actor_steps: 3000
  critic_steps: 2000
  q_weight: 2.5
