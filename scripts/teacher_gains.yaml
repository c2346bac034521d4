# Gains of the predictive CACC teacher per setting (scripts/tune_teacher.py --env aware --trials 120 --episodes 30 --seed 5000).
catchup-n5:
  k_p: 0.7116
  k_d: 1.8994
  k_a: 0.8729
  k_v: 0.436
  alpha: 0.9984
  beta: 0.922
catchup-n8:
  k_p: 0.5552
  k_d: 1.6105
  k_a: 0.6352
  k_v: 0.4231
  alpha: 0.9938
  beta: 0.9439
catchup-n10:
  k_p: 0.3629
  k_d: 1.2139
  k_a: 0.672
  k_v: 0.3016
  alpha: 0.9981
  beta: 0.9627
slowdown-n5:
  k_p: 0.7794
  k_d: 1.8257
  k_a: 0.2348
  k_v: 0.1327
  alpha: 0.0219
  beta: 0.8007
slowdown-n8:
  k_p: 0.1981
  k_d: 1.9318
  k_a: 0.414
  k_v: 0.0735
  alpha: 0.0386
  beta: 0.9719
slowdown-n10:
  k_p: 0.1035
  k_d: 1.4152
  k_a: 0.4542
  k_v: 0.0536
  alpha: 0.0504
  beta: 0.894
