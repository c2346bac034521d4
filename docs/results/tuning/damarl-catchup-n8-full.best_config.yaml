# best trial 49 of study 'damarl-catchup-n8-full': values [-16.513069139246678]
# train it with: sb3_cacc train --algo damarl --config docs/results/tuning/damarl-catchup-n8-full.best_config.yaml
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
  alpha_range: [0.17387856330485743, 0.5798210097604453]
  beta_range: [0.09863095575922562, 0.7053715768893299]
  reward_shaping: null
  collision_cost_to_go: true
  comm_range: 1
  max_delay: null
  delay_aware_filter: false
  randomize: null
  overrides: {w1: -1.1883792773414432, w2: -1.5464662145700092, w3: -0.5027609984551386,
    reward_divisor: 15.244940265372218}
learner:
  policy: AttentionPolicy
  learning_rate: 0.00022426892075986193
  critic_learning_rate: 0.001983607993188582
  lr_schedule: constant
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 128
  gamma: 0.99
  tau: 0.04471432581016006
  noise_type: normal
  noise_std: 0.09823572357401733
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
