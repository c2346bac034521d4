# DAMARL with a warm start, merged over sb3_cacc/configs/damarl.yaml: the recipe of the superseded warm-started
# models (out of the tree: git checkout 1cb4b7b -- models/warmstart; their page rows are
# docs/results/previous/damarl-warmstart.json).
# The script sets scenario, size, seed, timesteps, eval_freq (timesteps / 5) and buffer_size,
# and warm_start.controller_kwargs from scripts/teacher_gains.yaml for the setting.
algo: damarl
n_platoons: 8
eval_episodes: 10
checkpoint_freq: 0                # a checkpoint at the end only
env:
  overrides:
    collision_cost_to_go: true    # training only: a crash costs the rest of the episode (docs/learner.md)
learner:
  learning_starts: 0              # the replay buffer starts with the teacher's demonstrations
  batch_size: 128
  # the learner these models were trained with (before the from-scratch defaults)
  learning_rate: 5.0e-4
  critic_learning_rate: 2.5e-4
  gradient_steps: -1
  critic_action: proposal
  n_steps: 1
  reward_scale: 1.0
  actor_reg: 0.0
warm_start:
  controller: predictive          # delay-compensating CACC (sb3_cacc.controllers.PredictiveController)
  steps: 10000
  noise_std: 0.1
  actor_steps: 3000
  critic_steps: 2000
  q_weight: 2.5                   # TD3+BC's weight: the teacher stays in the actor loss
