# DAMARL with the training reward and filter gain ranges that the package's own Optuna study found
# (docs/results/tuning/: study damarl-catchup-n8, the shipped search space tuning/search_space.yaml,
# 50 trials of 100k platoon steps at catchup N = 8; its best trial, number 12, to full precision).
# Only what the study tuned differs from damarl.yaml: the reward the learner trains on (the
# paper's is w = (-1, -1, -0.2), C = 15; every evaluation still scores the paper's) and the
# ranges the policy's alpha and beta actions map onto (default [0, 1] each).
# Use: sb3_cacc train --algo damarl --config damarl_tuned (merged over damarl.yaml).
algo: damarl
env:
  alpha_range: [0.015232417566497534, 1.001438105259991]
  beta_range: [0.0014784751383031536, 0.7926363844897544]
  overrides:
    w1: -1.258834322127267
    w2: -0.6849376503451827
    w3: -0.8246397534310972
    reward_divisor: 26.351616344328825
