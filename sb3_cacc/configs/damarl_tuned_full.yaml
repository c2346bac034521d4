# DAMARL with the training reward, filter gain ranges and learner hyperparameters that the
# package's second Optuna study found (docs/results/tuning/: study damarl-catchup-n8-full, the
# search space tuning/search_space_full.yaml with the edges it had then, 50 trials of 100k
# platoon steps at catchup N = 8; its best trial, number 49, to full precision).
# Only what the study tuned differs from damarl.yaml: the reward the learner trains on (every
# evaluation still scores the paper's), the ranges of the policy's alpha and beta actions, and a
# faster critic and target networks (critic lr 2e-3 vs 5e-4, tau 0.045 vs 0.005).
# Use: sb3_cacc train --algo damarl --config damarl_tuned_full (merged over damarl.yaml).
algo: damarl
env:
  alpha_range: [0.17387856330485743, 0.5798210097604453]
  beta_range: [0.09863095575922562, 0.7053715768893299]
  overrides:
    w1: -1.1883792773414432
    w2: -1.5464662145700092
    w3: -0.5027609984551386
    reward_divisor: 15.244940265372218
learner:
  learning_rate: 0.00022426892075986193
  critic_learning_rate: 0.001983607993188582
  batch_size: 128
  noise_std: 0.09823572357401733
  tau: 0.04471432581016006
