adaptation:
  bound_abs: 0.002
  bound_rel: 0.5
  dead_zone: 0.05
  lyapunov_q: 1.0
  rate_k1: 0.0001
  rate_k2: 0.0001
atskf:
  adaptive: true
  alpha_max: 0.01
  alpha_min: 0.0001
  p0_gamma: 0.001
  p0_state: 0.001
  q_gamma: 1.0e-06
  q_state:
  - 1.0e-08
  - 1.0e-06
  - 1.0e-08
  - 1.0e-06
  - 1.0e-08
  - 1.0e-06
  - 1.0e-08
  - 1.0e-05
  - 1.0e-08
  - 1.0e-05
  - 1.0e-08
  - 1.0e-05
  - 0.0001
  - 0.0001
  - 0.0001
  - 0.0001
  r_meas:
  - 4.0e-06
  - 0.0001
  - 4.0e-06
  - 0.0001
  - 4.0e-06
  - 0.0001
  - 9.0e-06
  - 0.0001
  - 9.0e-06
  - 0.0001
  - 9.0e-06
  - 0.0001
clear_threshold: 0.05
compensation:
  deadband: 0.03
  gamma_max: 0.8
detect_threshold: 0.1
integral_limit: 3.0
lqr:
  q_integral:
  - 2
  - 2
  - 3
  - 1
  q_state:
  - 4
  - 1
  - 4
  - 1
  - 6
  - 1
  - 1
  - 0.05
  - 1
  - 0.05
  - 2
  - 0.1
  - 0
  - 0
  - 0
  - 0
  r_input: 6000.0
rbfnn:
  centers_per_input: 3
  input_index:
  - 5
  - 7
  - 9
  - 11
  input_scale:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  output_index:
  - 1
  - 3
  - 5
  - 7
  - 9
  - 11
  - 12
  - 13
  - 14
  - 15
  tau: 0.5
  threshold: 0.02
  w_max: 5.0
  width: 1.0
reference_rate_limit:
- 1.0
- 1.0
- 0.5
- 0.5
