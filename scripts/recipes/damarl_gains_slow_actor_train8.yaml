# DAMARL-gains trained on 8-vehicle platoons for a larger setting (issue 27; docs/experiments.md P23):
# damarl_gains_slow_actor.yaml with every training episode drawn at N = 8 (env.randomize.n_vehicles
# [8, 8]) while the setting's N (e.g. 10) sets the agent slots, the periodic evaluation and the model
# choice. One shared policy acts on any size, and P12 / P20 found the policy trained on N = 8 driving
# catchup N = 10 closer to the bar than the one trained there. For settings with N > 8 only.
# OUR EXTENSION, not the paper's DAMARL. No filter, no tuned gains, no teacher, no warm start.
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`
# (or `scripts/reproduce_paper.py --algos damarl_gains_slow_actor_train8@catchup:10`).
algo: damarl
checkpoint_freq: 10000            # every 10k platoon steps, all kept: the model is chosen on validation
checkpoint_keep: 0
env:
  ovm_filter: false
  predictive_gain_action: true
  predictive_gain_box: closing
  randomize:
    n_vehicles: [8, 8]            # training platoons; absent slots observe zeros and cannot collide
learner:
  learning_rate: 3.0e-5           # the actor's (the default config's 1e-4; the critic stays at 5e-4)
  critic_action: proposal
  noise_std: 0.03
  normalize_targets: true
  target_policy_noise: 0.05
  target_noise_clip: 0.1
