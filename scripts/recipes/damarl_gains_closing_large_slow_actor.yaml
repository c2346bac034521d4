# DAMARL-gains for large platoons with a slower actor (issue 27; docs/experiments.md P22):
# damarl_gains_closing_large.yaml (the closing gain box, per-agent normalised critic, exploration noise
# 0.03, TD3's default target smoothing 0.2 / 0.5) with the actor's learning rate 1e-4 -> 3e-5, as
# damarl_gains_slow_actor.yaml does for the small smoothing. Slowdown N = 8.
# OUR EXTENSION, not the paper's DAMARL. No filter, no tuned gains, no teacher, no warm start.
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`
# (or `scripts/reproduce_paper.py --algos damarl_gains_closing_large_slow_actor`).
algo: damarl
checkpoint_freq: 10000            # every 10k platoon steps, all kept: the model is chosen on validation
checkpoint_keep: 0
env:
  ovm_filter: false
  predictive_gain_action: true
  predictive_gain_box: closing
learner:
  learning_rate: 3.0e-5           # the actor's (the default config's 1e-4; the critic stays at 5e-4)
  critic_action: proposal
  noise_std: 0.03
  normalize_targets: true
  target_policy_noise: 0.2
  target_noise_clip: 0.5
