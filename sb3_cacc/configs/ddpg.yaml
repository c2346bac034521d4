# IDDPG: SB3's DDPG with one policy for every agent slot of the batched VecEnv (parameter-shared
# independent learners, sb3_cacc.wrappers.SharedPolicyVecEnv) on DAMARL's environment. Every step
# count is in platoon steps.
algo: ddpg
timesteps: 1000000        # platoon steps (paper: 1M); ends at the first multiple of n_platoons at or above
seed: 0
n_platoons: 8            # platoons simulated side by side
eval_freq: 50000          # platoon steps between evaluations (0 = off)
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000   # platoon steps between checkpoints (0 = only at the end)
log_freq: 1000            # platoon steps between TensorBoard / diagnostics.csv rows (0 = off)
final_eval_episodes: 50
env:                      # DAMARL's MDP: delay-aware observations and the OVM filter, so only the learner differs
  scenario: catchup
  n_vehicles: 8
  preset: liu2024
  delay: null             # null = the preset's tau (0.5 s for liu2024)
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: true       # the pending commands in each token
  ovm_filter: true        # actions (alpha, beta, u_hat) through the OVM filter
  alpha_range: [0.0, 1.0]
  beta_range: [0.0, 1.0]
  reward_shaping: null    # null = the preset's (off for liu2024)
  collision_cost_to_go: true  # training only: a crash costs the frozen platoon's discounted tail
  comm_range: 1
  overrides: {}           # Preset fields: w1, w2, w3, reward_divisor (C), horizon, ...
learner:
  policy: MlpPolicy
  learning_rate: 5.0e-4
  critic_learning_rate: null     # SB3 learners: one rate for every network
  lr_schedule: constant          # or linear (falls to 0 over the run)
  buffer_size: 200000            # platoon transitions (x n_vehicles agent transitions)
  learning_starts: 10000         # platoon steps of random actions first
  batch_size: 256                # agent transitions per gradient step
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1                 # exploration noise std ([-1, 1] units)
  policy_delay: 1                 # not used (DDPG updates the actor every step)
  target_policy_noise: 0.0           # not used (no target smoothing)
  target_noise_clip: 0.5
  train_freq: 1                  # update every VecEnv step (n_platoons platoon steps)
  gradient_steps: 1
  net_arch: [400, 300]            # actor and critic after the extractor
  share_parameters: true         # one policy for every agent slot (SharedPolicyVecEnv)
  critic_action: proposal        # SB3 learners: no other
  n_steps: 1                     # n-step returns (SB3's n-step buffer, per agent slot)
  reward_scale: 1.0              # SB3 learners: not available
  actor_reg: 0.0                 # SB3 learners: not available
  policy_kwargs:                 # the attention extractor over each agent's tokens (DAMARL's actor, docs/spec.md §9)
    features_extractor_class: AttentionExtractor
    features_extractor_kwargs: {encoder_arch: [64, 64], attention_dim: 128, n_heads: 2, decoder_arch: [128]}
  algo_kwargs: {}
  device: auto
warm_start:                     # multi-agent learners only (damarl/maddpg): keep it off
  controller: null
  controller_kwargs: {}
  steps: 20000
  noise_std: 0.1
  actor_steps: 2000
  critic_steps: 2000
  learning_rate: 1.0e-3
  q_weight: null
