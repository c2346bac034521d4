# IPPO: SB3's PPO with one policy for every agent slot of the batched VecEnv (parameter-shared
# independent learners, sb3_cacc.wrappers.SharedPolicyVecEnv) on DAMARL's environment. Every step
# count is in platoon steps except algo_kwargs.n_steps (steps per agent slot, SB3's meaning).
algo: ppo
timesteps: 1000000        # platoon steps (paper: 1M); runs end at the first multiple of n_steps x n_platoons at or above
seed: 0
n_platoons: 32            # platoons simulated side by side (32 x 8 = 256 agent slots)
eval_freq: 50000          # platoon steps between evaluations (0 = off)
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000   # platoon steps between checkpoints (0 = only at the end)
log_freq: 4096            # platoon steps between TensorBoard / diagnostics.csv rows (0 = off)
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
  overrides:              # Preset fields: w1, w2, w3, reward_divisor (C), horizon, ...
    reward_divisor: 150.0  # C = 150: training reward / 10 (like DAMARL's learner.reward_scale 0.1): a value scale
                           # the critic can fit; R-bar and every evaluation keep the preset's C = 15
learner:
  policy: MlpPolicy
  learning_rate: 3.0e-4
  critic_learning_rate: null     # SB3 learners: one rate for every network
  lr_schedule: constant          # or linear (falls to 0 over the run)
  buffer_size: 200000            # not used (ppo has no replay buffer)
  learning_starts: 0             # not used
  batch_size: 512                # minibatch of agent transitions; divides every rollout (n_steps x n_platoons = 512 x N)
  gamma: 0.99
  tau: 0.005                     # not used
  noise_type: none               # not used (a stochastic policy explores)
  noise_std: 0.0
  policy_delay: 1                # not used
  target_policy_noise: 0.0       # not used
  target_noise_clip: 0.5         # not used
  train_freq: 1                  # not used
  gradient_steps: 1              # not used
  net_arch: {pi: [64], vf: [64]}   # heads after the extractor
  share_parameters: true         # one policy for every agent slot (SharedPolicyVecEnv)
  critic_action: proposal        # SB3 learners: no other
  n_steps: 1                     # off-policy n-step returns; PPO's rollout length is algo_kwargs.n_steps
  reward_scale: 1.0              # SB3 learners: not available
  actor_reg: 0.0                 # SB3 learners: not available
  policy_kwargs:                 # the attention extractor over each agent's tokens (DAMARL's actor, docs/spec.md §9)
    features_extractor_class: AttentionExtractor
    features_extractor_kwargs: {encoder_arch: [64, 64], attention_dim: 128, n_heads: 2, decoder_arch: [128]}
    share_features_extractor: false  # one extractor each for actor and critic: the value loss does not drown the policy's
  algo_kwargs:
    n_steps: 16                  # per slot: a rollout is 16 x 256 = 4096 agent transitions (512 platoon steps)
    n_epochs: 10
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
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
