# ConseNet (Chu et al., ICLR 2020; the paper's Table I/II column): per-agent recurrent A2C whose
# critic parameters (LSTM + value head) are averaged with the neighbours' after every update.
# Needs per-agent networks (a2c.share_parameters: null = per agent).
# The paper's comparison setting: liu2024 preset, tau = 0.5 s, delay-unaware observation, and
# Chu et al.'s discrete OVM-gain action (alpha, beta) in {0, 0.5}^2, executed as u'(alpha, beta).
# For the continuous acceleration action: env.gain_action=false a2c.action_type=continuous.
# Every step count is in platoon steps. The learner (below) / warm_start sections are not used by
# this family (warm_start's defaults are filled in).
algo: consenet
timesteps: 1000000        # platoon steps (paper: 1M)
seed: 0
n_platoons: 8             # platoons simulated side by side (each update sees n_platoons x n_steps steps)
eval_freq: 50000          # platoon steps between evaluations (0 = off)
eval_episodes: 10
eval_seed: 1000000
checkpoint_freq: 100000   # platoon steps between checkpoints (0 = only at the end)
final_eval_episodes: 50
env:
  scenario: catchup
  n_vehicles: 8
  preset: liu2024
  delay: null             # null = the preset's tau (0.5 s for liu2024)
  sensor_delay: 0.0
  comm_delay: 0.0
  delay_aware: false      # the baselines do not see the pending commands
  ovm_filter: false
  gain_action: true       # action (alpha, beta) -> OVM command u'(alpha, beta) (Chu et al.'s control)
  alpha_range: [0.0, 1.0]
  beta_range: [0.0, 1.0]
  reward_shaping: null    # null = the preset's (off for liu2024)
  comm_range: 1           # neighbours on each side: tokens, fingerprints, messages, consensus
  overrides:              # Preset fields: w1, w2, w3, reward_divisor (C), horizon, ...
    collision_cost_to_go: true  # training only: a crash costs the frozen platoon's penalty to the horizon
learner:                  # not used by this family: the values its run folders' config.yml has held since
  policy: MlpPolicy       # before issue 28 (the LearnerConfig defaults then), so --resume-if-exists and
  learning_rate: 5.0e-4   # scripts/reproduce_paper.py still recognise those runs
  critic_learning_rate: 2.5e-4
  learning_starts: 10000
  batch_size: 256
  gradient_steps: 1
  net_arch: [400, 300]
  critic_action: proposal
  n_steps: 1
  reward_scale: 1.0
  actor_reg: 0.0
a2c:
  n_steps: 60             # VecEnv steps per update (Chu: 60)
  learning_rate: 5.0e-4   # RMSprop (Chu)
  gamma: 0.99
  spatial_discount: 0.9   # alpha: reward of agent i = sum_j alpha^|i-j| r_j (Chu: 0.9)
  entropy_coef: 0.05      # (Chu)
  value_coef: 0.5         # (Chu)
  max_grad_norm: 40.0     # (Chu)
  reward_norm: 1000.0     # rewards / 1000 (Chu: / 800 or / 5000 on a reward without C = 15; see docs/learner.md)
  reward_clip: null       # null = no clip
  rms_alpha: 0.99
  rms_eps: 1.0e-5
  n_fc: 64
  n_lstm: 64
  action_type: discrete   # discrete (OVM gains, needs env.gain_action) or continuous (Gaussian)
  gain_values: [0.0, 0.5] # alpha and beta each take these values: 4 actions (Chu)
  share_parameters: null  # null = the algo's default (shared; per agent for consenet)
  fingerprints: true      # neighbours' last policies as inputs
  log_std_init: -0.5      # Gaussian policy only
  log_interval: 10        # updates between TensorBoard dumps
  normalize_advantage: false  # PPO-style per-agent standardisation (not in Chu et al.)
  device: cpu
