# Gains of the predictive CACC teacher per setting (scripts/tune_teacher.py --env unaware --trials 120 --episodes 30 --seed 5000).
catchup-n5:
  k_p: 0.4262
  k_d: 1.2396
  k_a: 0.7628
  k_v: 0.4325
catchup-n8:
  k_p: 0.227
  k_d: 0.8037
  k_a: 0.8648
  k_v: 0.2258
catchup-n10:
  k_p: 0.1308
  k_d: 0.4818
  k_a: 0.8789
  k_v: 0.1491
slowdown-n5:
  k_p: 0.2222
  k_d: 1.5444
  k_a: 0.3544
  k_v: 0.0652
slowdown-n8:
  k_p: 0.0646
  k_d: 1.1856
  k_a: 0.7143
  k_v: 0.0314
slowdown-n10:
  k_p: 0.0819
  k_d: 1.2689
  k_a: 0.4222
  k_v: 0.0582
