# Default study definition of `sb3_cacc tune`: the training reward's weights and scale and the
# OVM filter's gain ranges (docs/spec.md §5, §8). Every trial is scored on the *paper's* reward
# (w = (-1, -1, -0.2), C = 15) on held-out seeds, so trials are comparable whatever they train on.
#
# params: dotted keys of the train config (as in `sb3_cacc train --set KEY=VALUE`; `env.w1` is
# short for `env.overrides.w1`). Types: float / int (low, high, optional log or step),
# categorical (choices), range (a [low, high] pair: each end from its own interval, which may not
# overlap). A key that is not in the train config, or an empty interval, is refused with a
# one-line error. Learner hyperparameters: see search_space_full.yaml.
#
# study: defaults for the tune flags (any flag given on the command line wins). Every worker of
# a study must run with the same definition; a worker joining with other settings is refused.
study:
  algo: damarl
  scenario: catchup
  n_vehicles: 8
  timesteps: 100000        # platoon steps of training per trial
  n_trials: 50             # the study's budget, over all workers
  eval_episodes: 20        # final held-out evaluation of each trial
  n_evaluations: 2         # intermediate evaluations for the median pruner
  max_collisions: 0        # constraint on the final evaluation

params:
  # reward weights (the paper: -1, -1, -0.2) and scale C (the paper: 15). The reward is
  # (w1 e_h² + w2 e_v² + w3 u²) / C, so only the ratios w/C matter for the learner up to the
  # collision penalty -G/C, which C alone moves: tuning all four explores both.
  env.w1: {type: float, low: -2.0, high: -0.25}
  env.w2: {type: float, low: -2.0, high: -0.25}
  env.w3: {type: float, low: -1.0, high: -0.01}
  env.reward_scale: {type: float, low: 5.0, high: 50.0, log: true}
  # filter gain ranges (default [0, 1] each): the policy's α and β actions map onto them
  env.alpha_range: {type: range, low: [0.0, 0.3], high: [0.5, 2.0]}
  env.beta_range: {type: range, low: [0.0, 0.3], high: [0.5, 2.0]}
