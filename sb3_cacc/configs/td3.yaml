# Plain SB3 TD3: one policy for every agent slot of the batched VecEnv (independent learners,
# shared parameters) on the delayed environment, without the action buffer in the observation
# or the OVM filter. Every step count is in platoon steps.
algo: td3
timesteps: 1000000        # platoon steps (paper: 1M)
seed: 0
n_platoons: 8             # platoons simulated side by side
eval_freq: 50000          # platoon steps between evaluations (0 = off)
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000   # platoon steps between checkpoints (0 = only at the end)
log_freq: 1000            # platoon steps between TensorBoard / diagnostics.csv rows (0 = off)
checkpoint_keep: 3        # model checkpoints kept (the newest; 0 = all)
final_eval_episodes: 50
env:
  scenario: catchup
  n_vehicles: 8
  preset: liu2024
  delay: null             # null = the preset's tau (0.5 s for liu2024)
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: false
  ovm_filter: false
  alpha_range: [0.0, 1.0]
  beta_range: [0.0, 1.0]
  reward_shaping: null    # null = the preset's (off for liu2024)
  collision_cost_to_go: true  # training only: a crash costs the frozen platoon's discounted tail
  comm_range: 1
  overrides: {}           # Preset fields: w1, w2, w3, reward_divisor (C), horizon, ...
learner:
  policy: MlpPolicy
  learning_rate: 5.0e-4
  critic_learning_rate: null     # td3: one rate for both
  buffer_size: 200000          # platoon transitions
  learning_starts: 10000        # platoon steps
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  train_freq: 1
  gradient_steps: 1             # per VecEnv step (n_platoons platoon steps)
  net_arch: [400, 300]
  share_parameters: true
  critic_action: proposal       # td3: SB3's TD3 has no other
  n_steps: 1                    # SB3's n-step buffer works too (per agent slot)
  reward_scale: 1.0             # td3: not available (SB3's TD3)
  actor_reg: 0.0                # td3: not available (SB3's TD3)
  policy_kwargs: {}             # e.g. {features_extractor_class: AttentionExtractor} (sb3_cacc.common.torch_layers)
  algo_kwargs: {}               # more keywords of SB3's TD3 constructor
  device: auto
warm_start:                     # optional start from a classical controller (sb3_cacc.warm_start)
  controller: null              # null = off; predictive, linear or ovm (damarl/maddpg only)
  controller_kwargs: {}         # the teacher's gains
  steps: 20000                  # platoon steps of teacher demonstrations in the replay buffer
  noise_std: 0.1                # noise on the teacher's actions while demonstrating ([-1, 1] units)
  actor_steps: 2000             # behaviour-cloning gradient steps
  critic_steps: 2000            # critic-only gradient steps with the cloned actor fixed
  learning_rate: 1.0e-3         # Adam step size of behaviour cloning
  q_weight: null                # keep the teacher in the actor loss: -q_weight Q/mean|Q| + |mu - teacher|^2
