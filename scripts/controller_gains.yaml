# Tuned classical controllers per setting: scripts/tune_controllers.py --trials 200 --episodes 100 --seed 5000
predictive_tuned:
  catchup-n5:
    gains:
      k_p: 0.3486
      k_d: 0.9563
      k_a: 1.0529
      k_v: 0.1299
    objective: -13.7956
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11454531
  catchup-n8:
    gains:
      k_p: 1.6857
      k_d: 4.1958
      k_a: 1.5257
      k_v: 0.8396
    objective: -14.5106
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11653500
  catchup-n10:
    gains:
      k_p: 0.5173
      k_d: 1.3132
      k_a: 1.27
      k_v: 0.2862
    objective: -14.8756
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11483395
  slowdown-n5:
    gains:
      k_p: 2.5453
      k_d: 9.2941
      k_a: 1.0551
      k_v: 0.3965
    objective: -14.4427
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11950486
  slowdown-n8:
    gains:
      k_p: 1.628
      k_d: 9.6624
      k_a: 1.8536
      k_v: 0.4049
    objective: -21.6608
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11917995
  slowdown-n10:
    gains:
      k_p: 1.2831
      k_d: 9.5205
      k_a: 0.9563
      k_v: 0.4096
    objective: -26.1872
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11929404
linear_tuned:
  catchup-n5:
    gains:
      k_p: 0.2941
      k_d: 0.8174
      k_a: 1.4181
      k_v: 0.3127
    objective: -14.386
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11255903
  catchup-n8:
    gains:
      k_p: 0.2607
      k_d: 0.7009
      k_a: 1.577
      k_v: 0.3503
    objective: -15.6307
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11200349
  catchup-n10:
    gains:
      k_p: 0.1537
      k_d: 0.5376
      k_a: 0.8244
      k_v: 0.1719
    objective: -16.1885
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11534900
  slowdown-n5:
    gains:
      k_p: 0.1719
      k_d: 1.2813
      k_a: 0.9887
      k_v: 0.0348
    objective: -14.6579
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11793674
  slowdown-n8:
    gains:
      k_p: 0.1128
      k_d: 1.2785
      k_a: 0.251
      k_v: 0.0692
    objective: -22.1824
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11644637
  slowdown-n10:
    gains:
      k_p: 0.0798
      k_d: 1.2836
      k_a: 0.3624
      k_v: 0.0584
    objective: -26.8072
    trials: 200
    episodes: 100
    seed: 5000
    tuning_platoon_steps: 11616544
