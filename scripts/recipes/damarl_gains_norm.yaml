# DAMARL-gains, second recipe (issue 27; docs/experiments.md P5): the predictive gain action in the
# classical tuner's search space (env.predictive_gain_box: wide, k_p and k_d log-scaled), the critic's
# heads trained on per-agent normalised TD errors (learner.normalize_targets), exploration noise 0.03.
# OUR EXTENSION, not the paper's DAMARL. No filter, no tuned gains, no teacher, no warm start.
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`.
algo: damarl
checkpoint_freq: 10000            # every 10k platoon steps, all kept: the model is chosen on validation
checkpoint_keep: 0
env:
  ovm_filter: false
  predictive_gain_action: true
  predictive_gain_box: wide
learner:
  critic_action: proposal
  noise_std: 0.03
  normalize_targets: true
