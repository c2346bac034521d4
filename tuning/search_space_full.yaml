# The default study (search_space.yaml) plus the learner's hyperparameters: learning rates,
# batch size, exploration noise and the target networks' Polyak coefficient τ.
# The critic's learning rate and τ reach up to 5e-3 and 0.1 since 2026-12-25: the package's own
# study of this space (docs/results/tuning/) put its best trials at the old upper edges (2e-3, 0.05);
# that study ran with those edges (its journal holds the space it used).
study:
  algo: damarl
  scenario: catchup
  n_vehicles: 8
  timesteps: 200000
  n_trials: 100
  eval_episodes: 20
  n_evaluations: 3
  max_collisions: 0

params:
  env.w1: {type: float, low: -2.0, high: -0.25}
  env.w2: {type: float, low: -2.0, high: -0.25}
  env.w3: {type: float, low: -1.0, high: -0.01}
  env.reward_scale: {type: float, low: 5.0, high: 50.0, log: true}
  env.alpha_range: {type: range, low: [0.0, 0.3], high: [0.5, 2.0]}
  env.beta_range: {type: range, low: [0.0, 0.3], high: [0.5, 2.0]}
  learner.learning_rate: {type: float, low: 1.0e-4, high: 2.0e-3, log: true}          # actor (paper 5e-4)
  learner.critic_learning_rate: {type: float, low: 5.0e-5, high: 5.0e-3, log: true}   # critic (paper 2.5e-4)
  learner.batch_size: {type: categorical, choices: [64, 128, 256, 512]}
  learner.noise_std: {type: float, low: 0.02, high: 0.4}                               # fraction of the half-range
  learner.tau: {type: float, low: 0.001, high: 0.1, log: true}
