algo: damarl
env:
  scenario: catchup
  n_vehicles: 5
  preset: liu2024
  delay: null
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: true
  ovm_filter: true
  alpha_range: [0.0, 1.0]
  beta_range: [0.0, 1.0]
  reward_shaping: null
  comm_range: 1
  overrides: {collision_cost_to_go: true}
learner:
  policy: AttentionPolicy
  learning_rate: 0.0005
  critic_learning_rate: 0.00025
  buffer_size: 30000
  learning_starts: 0
  batch_size: 128
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  train_freq: 1
  gradient_steps: -1
  net_arch:
    pi: []
    qf: [128, 128]
  share_parameters: true
  policy_kwargs: {}
  device: auto
warm_start:
  controller: predictive
  controller_kwargs: {k_p: 0.7116, k_d: 1.8994, k_a: 0.8729, k_v: 0.436, alpha: 0.9984,
    beta: 0.922}
  steps: 10000
  noise_std: 0.1
  actor_steps: 3000
  critic_steps: 2000
  learning_rate: 0.001
  q_weight: 2.5
timesteps: 20000
seed: 1
n_platoons: 8
eval_freq: 4000
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 0
final_eval_episodes: 50
