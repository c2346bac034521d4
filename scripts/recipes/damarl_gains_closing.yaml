# DAMARL-gains, the best recipe so far (issue 27; docs/experiments.md P8 and P13): the predictive gain
# action in the classical tuner's search space with a k_p floor that closes gaps
# (env.predictive_gain_box: closing, k_p in [0.2, 4], k_d in [0.05, 10] log-scaled), the critic's heads
# trained on per-agent normalised TD errors, exploration noise 0.03 and TD3's target smoothing noise
# scaled down with it (0.2 -> 0.05, clip 0.5 -> 0.1; 0 is much worse in catchup, P13). Best at N = 5;
# at N = 8 TD3's default smoothing (0.2 / 0.5, P8) did better on three of four seeds (P13 at N = 8).
# OUR EXTENSION, not the paper's DAMARL. No filter, no tuned gains, no teacher, no warm start.
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`
# (or `scripts/reproduce_paper.py --algos damarl_gains_closing`).
algo: damarl
checkpoint_freq: 10000            # every 10k platoon steps, all kept: the model is chosen on validation
checkpoint_keep: 0
env:
  ovm_filter: false
  predictive_gain_action: true
  predictive_gain_box: closing
learner:
  critic_action: proposal
  noise_std: 0.03
  normalize_targets: true
  target_policy_noise: 0.05
  target_noise_clip: 0.1
