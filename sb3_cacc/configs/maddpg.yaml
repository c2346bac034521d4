# MADDPG baseline (docs/spec.md §9): centralized DDPG-style critic (policy_delay 1, no target
# smoothing), MLP actor, on the same delayed environment without the action buffer in the
# observation and without the OVM filter, with the fixes of DAMARL's from-scratch recipe that
# apply to it (n-step returns, reward scale, anti-saturation, collision cost-to-go). Every step
# count is in platoon steps.
algo: maddpg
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
  learning_rate: 1.0e-4         # actor (the from-scratch recipe of damarl.yaml)
  critic_learning_rate: 5.0e-4  # critic
  buffer_size: 200000          # platoon transitions
  learning_starts: 5000         # platoon steps
  batch_size: 128
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_delay: 1
  target_policy_noise: 0.0
  target_noise_clip: 0.5
  train_freq: 1
  gradient_steps: 2             # per VecEnv step of n_platoons (8) platoons: 1 per 4 platoon steps
  net_arch: {pi: [64, 64], qf: [128, 128]}
  share_parameters: true
  critic_action: proposal       # no filter: the proposal is the executed command (clipped)
  n_steps: auto                 # action delay k + 1 = 6 at tau = 0.5 s
  reward_scale: 0.1             # multiplier on the learner's rewards (R-bar unchanged; the env's divisor: reward_divisor)
  actor_reg: 0.01               # L2 on the actor's pre-tanh output
  actor_learning_starts: 0      # platoon steps of critic-only updates before the actor learns (P17)
  compile_updates: auto         # torch.compile the update for runs >= 100k platoon steps (~1.3x on CPU, needs g++)
  policy_kwargs: {}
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
