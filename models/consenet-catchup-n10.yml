algo: consenet
env:
  scenario: catchup
  n_vehicles: 10
  preset: liu2024
  delay: null
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: false
  ovm_filter: false
  gain_action: true
  alpha_range: [0.0, 1.0]
  beta_range: [0.0, 1.0]
  reward_shaping: null
  collision_cost_to_go: true
  comm_range: 1
  max_delay: null
  delay_aware_filter: false
  randomize: null
  overrides: {collision_cost_to_go: true}
learner:
  policy: MlpPolicy
  learning_rate: 0.0005
  critic_learning_rate: 0.00025
  lr_schedule: constant
  buffer_size: 200000
  learning_starts: 10000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  train_freq: 1
  gradient_steps: 1
  net_arch: [400, 300]
  share_parameters: true
  critic_action: proposal
  n_steps: 1
  reward_scale: 1.0
  actor_reg: 0.0
  policy_kwargs: {}
  algo_kwargs: {}
  device: auto
warm_start:
  controller: null
  controller_kwargs: {}
  steps: 20000
  noise_std: 0.1
  actor_steps: 2000
  critic_steps: 2000
  learning_rate: 0.001
  q_weight: null
a2c:
  n_steps: 60
  learning_rate: 0.0005
  gamma: 0.99
  spatial_discount: 0.9
  entropy_coef: 0.05
  value_coef: 0.5
  max_grad_norm: 40.0
  reward_norm: 1000.0
  reward_clip: null
  rms_alpha: 0.99
  rms_eps: 1.0e-05
  n_fc: 64
  n_lstm: 64
  action_type: discrete
  gain_values: [0.0, 0.5]
  share_parameters: null
  fingerprints: true
  log_std_init: -0.5
  log_interval: 10
  normalize_advantage: false
  device: cpu
timesteps: 200000
seed: 1
n_platoons: 8
eval_freq: 10000
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000
log_freq: 1000
checkpoint_keep: 3
final_eval_episodes: 50
