# DAMARL-gains — OUR EXTENSION, not the paper's DAMARL (issue 27): MATD3 with the attention policy
# on the delay-aware observation, where each agent's action is the four gains (k_p, k_d, k_a, k_v)
# of the delay-compensating CACC law, executed by the env on the state predicted for when the
# command runs (sb3_cacc.envs.pipeline.PredictiveGainStage). No OVM filter, no tuned gains, no
# demonstrations, no teacher: the gains' box is fixed in the code (PREDICTIVE_GAIN_RANGES:
# k_p in [0, 1], k_d in [0, 2], k_a in [0, 1], k_v in [0, 0.5], chosen before any tuning) and the
# policy learns from the reward alone. The critics value the gains (critic_action: proposal).
# Merged over sb3_cacc/configs/damarl.yaml; `sb3_cacc train --algo damarl --config THIS_FILE`.
algo: damarl
checkpoint_freq: 10000            # every 10k platoon steps, all kept: the model is chosen on validation
checkpoint_keep: 0                # episodes among them (the pilot's curves dip and recover: P2)
env:
  ovm_filter: false
  predictive_gain_action: true
learner:
  critic_action: proposal
