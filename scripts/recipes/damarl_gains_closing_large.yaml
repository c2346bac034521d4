# DAMARL-gains for large platoons (N >= 8; issue 27, docs/experiments.md P8 and "P13 at N = 8"):
# damarl_gains_closing.yaml with TD3's default target smoothing (0.2, clip 0.5). At N = 8 the smaller
# smoothing of the N = 5 recipe did worse on three of four seeds and collided once in 500 test episodes;
# with TD3's default every P8 seed was collision-free at N = 8 and 10.
# OUR EXTENSION, not the paper's DAMARL. No filter, no tuned gains, no teacher, no warm start.
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`
# (or `scripts/reproduce_paper.py --algos damarl_gains_closing_large`).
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
  target_policy_noise: 0.2
  target_noise_clip: 0.5
