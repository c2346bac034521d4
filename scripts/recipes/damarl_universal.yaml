# DAMARL-universal (issue 14): one shared attention policy for any platoon size, scenario and
# delay, trained from scratch. Merged over sb3_cacc/configs/damarl.yaml (the from-scratch recipe
# of docs/learner.md); what differs is the environment: every episode of every platoon draws its
# size N in 3..16 (16 agent slots, the absent ones masked), its scenario, and each vehicle's
# actuator delay in [0, 1.0] s and sensor / V2V delays in [0, 0.2] s. The observation holds
# pending commands up to max_delay = 1.5 s, so the model also runs (untrained) at 1.0-1.5 s.
# Run it with scripts/train_universal.py (or sb3_cacc train --config this file --out DIR).
algo: damarl
timesteps: 3000000                # platoon steps; the per-setting models trained 1M on one setting
n_platoons: 16
eval_freq: 100000                 # periodic evaluation on the base setting (N = 16, catchup, tau = 0.5 s)
eval_episodes: 10
checkpoint_freq: 100000
final_eval_episodes: 0            # the grid evaluation of the results page scores the model
env:
  scenario: catchup               # the base setting: periodic evaluation
  n_vehicles: 16                  # = the largest drawn size: the agent slots (set by randomize.n_vehicles)
  delay: 0.5
  ovm_filter: true
  delay_aware_filter: true        # u' vs u_hat on the state at execution time (docs/learner.md)
  max_delay: 1.5                  # s: observation width for every delay up to 1.5 s
  randomize:
    n_vehicles: [3, 16]
    scenarios: [catchup, slowdown]
    delay: [0.0, 1.0]
    sensor_delay: [0.0, 0.2]
    comm_delay: [0.0, 0.2]
    heterogeneous: true           # one draw per vehicle
learner:
  buffer_size: 200000             # platoon transitions of 16 slots x 111 floats: about 2.9 GB
  gradient_steps: 4               # per VecEnv step of 16 platoons: 1 per 4 platoon steps, as the per-setting models
  n_steps: auto                   # the longest drawn actuator delay + 1 = 11
