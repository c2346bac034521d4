# best trial 12 of study 'damarl-catchup-n8': values [-18.81288921261701]
# train it with: sb3_cacc train --algo damarl --config docs/results/tuning/damarl-catchup-n8.best_config.yaml
algo: damarl
env:
  scenario: catchup
  n_vehicles: 8
  preset: liu2024
  delay: null
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: true
  ovm_filter: true
  gain_action: false
  predictive_gain_action: false
  predictive_gain_box: generic
  alpha_range: [0.015232417566497534, 1.001438105259991]
  beta_range: [0.0014784751383031536, 0.7926363844897544]
  reward_shaping: null
  collision_cost_to_go: true
  comm_range: 1
  max_delay: null
  delay_aware_filter: false
  randomize: null
  overrides: {w1: -1.258834322127267, w2: -0.6849376503451827, w3: -0.8246397534310972,
    reward_divisor: 26.351616344328825}
learner:
  policy: AttentionPolicy
  learning_rate: 0.0001
  critic_learning_rate: 0.0005
  lr_schedule: constant
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 128
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  train_freq: 1
  gradient_steps: 3
  net_arch:
    pi: []
    qf: [128, 128]
  share_parameters: true
  critic_action: executed
  n_steps: auto
  reward_scale: 0.1
  actor_reg: 0.01
  normalize_targets: false
  actor_objective: own
  actor_learning_starts: 0
  compile_updates: true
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
timesteps: 100000
seed: 0
n_platoons: 16
eval_freq: 50000
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000
log_freq: 1000
checkpoint_keep: 3
final_eval_episodes: 50
init_model: null
