# AFTTCS and baseline MRAC settings (shared by both controllers: the baseline differs only in the
# three features the paper's conclusion names, see qafttc_mav/afttcs/controller.py).
# Tuning history and the figures behind each choice: the issue notes and README.
lqr:
  # x_a ordering: x, x', y, y', z, z', phi, phi', theta, theta', psi, psi', F1..F4
  q_state: [4, 1, 4, 1, 6, 1, 1, 0.05, 1, 0.05, 2, 0.1, 0, 0, 0, 0]
  # e1 of x, y, z, psi (afttcs only). Gentle on x and y: a strong horizontal integral winds up
  # while a slower (uncertain) plant lags the reference and overshoots (scenario 1: x RMS 0.358
  # with weight 0.5 against 0.346 with 0.01); strong on z, where it removes the thrust offset.
  q_integral: [0.01, 0.01, 3, 0.01]
  r_input: 6000.0                 # per PWM input (u is O(0.03)); 2000 saturated on every step
adaptation:                       # eq. 41 (K-hat_2 = -K-hat_1 S is tied, see afttcs/mrac.py)
  rate_k1: 1.0e-4
  dead_zone: 0.05                 # on sqrt(e^T P e)
  bound_rel: 0.5                  # projection: |K-hat - K| <= 0.5 |K| + 0.01
  bound_abs: 0.01                 # 0.002 bound the zero-nominal entries (mrac, scenarios 2-3)
  lyapunov_q: 1.0                 # eq. 44: Q = I
atskf:                            # eq. 12-29
  # diag Q^x (x_a ordering). The thrust and angular-rate states carry the model mismatch: with
  # 1e-4 on the thrusts, delta A = -40 % (scenario 1) looked like gamma1 = 0.33 during a pitch
  # manoeuvre and the compensation loop diverged; 1e-2 lets transients go to the state and
  # leaves persistent offsets (faults) to gamma.
  q_state: [1.0e-8, 1.0e-6, 1.0e-8, 1.0e-6, 1.0e-8, 1.0e-6, 1.0e-8, 1.0e-4, 1.0e-8, 1.0e-4, 1.0e-8, 1.0e-4, 1.0e-2, 1.0e-2, 1.0e-2, 1.0e-2]
  # diag R: the measurement noise of configs/qballx4.yaml squared (x_p ordering)
  r_meas: [4.0e-6, 1.0e-4, 4.0e-6, 1.0e-4, 4.0e-6, 1.0e-4, 9.0e-6, 1.0e-4, 9.0e-6, 1.0e-4, 9.0e-6, 1.0e-4]
  q_gamma: 1.0e-6
  p0_state: 1.0e-3
  p0_gamma: 1.0e-3                # 1e-2 gave a 0.066 start-up false alarm
  adaptive: true
  alpha_min: 1.0e-4               # eq. 15 eigenvalue floor (2e-3 gave sigma(gamma-hat) = 0.03)
  alpha_max: 1.0e-2
fdd:                              # where the ATSKF knows its input model is wrong (FDDConfig)
  rate_margin: 0.9                # predicted thrust rate beyond 90 % of eq. 6's limit: rate-limited
  q_thrust_unmodelled: 1.0        # Q^x of a rate-limited motor's thrust, N^2
  unmodelled_hold_steps: 5        # and for 5 periods (0.1 s) after
  uncertainty: 0.4                # relative uncertainty of the entries delta A scales (scenario 1: 40 %)
  q_thrust_missing: 1.0           # Q^x of every thrust in a period whose applied input is unknown
  ground_height_m: 0.03           # measured height at or below this: in ground contact, gamma-hat not learned
  spin_max_radps: 1.5             # |yaw rate| above this: spinning (eq. 1 has no gyroscopic terms), gamma-hat not learned
rbfnn:                            # eq. 37-40; weights learned by the ATSKF (afttcs/rbfnn.py)
  input_index: [5, 7, 9, 11]      # z', phi', theta', psi'
  input_scale: [1.0, 1.0, 1.0, 1.0]
  # the rows where the model error is identifiable from what is measured: x, x', y, y', z, phi,
  # theta, psi (not the thrust-driven rows: docs/design-choices.md, "RBFNN (eq. 37-40)")
  output_index: [0, 1, 2, 3, 4, 6, 8, 10]
  centers_per_input: 1            # one centre: the paper's delta A is constant over the flight
  width: 2.0
  p0_weight: 0.1                  # prior variance of a weight (a relative model error of 0.3)
  motor_lag: false                # a second weight on thrust-driven rows (not identifiable)
  # eq. 37: off. On, scenario 1 (10 seeds) RMS x 0.3368 / y 0.2599 against 0.3428 / 0.2634
  # off, but overshoot x 0.121 / y 0.107 against 0.063 / 0.056 (mrac 0.067 / 0.061): README
  modify_reference: false
  w_max: 5.0
  threshold: 0.02                 # Remark 3, with modify_reference
compensation:                     # eq. 51
  gamma_max: 0.8
  deadband: 0.06
relaxed_hover:                    # yaw given up after a motor loss (afttcs/relaxed_hover.py; rigid_body plant)
  enabled: true
  margin: 0.05                    # hand over when a motor's capacity is below m g / 4 (3.43 N) less 5 % (LOE 0.55)
  release: 0.15                   # hand back when every capacity is above m g / 4 and 15 %
  hold_s: 0.02                    # either held this long
  loss_window_s: 0.16             # a sudden loss (a motor stopping) read from the body rates over 8 periods (afttcs/loss_detector.py)
  loss_threshold: 25.0            # hand over at once when its statistic passes this (chi-square units)
  q_rate: 1.0                     # LQR weights: body rates p, q
  q_direction: 100.0              # the thrust direction's error (30 lost LOE 0.9 after a 1.2 m step)
  q_thrust: 0.01                  # the thrust differences F3 - F4, F1 - F2 (N^-2)
  r_thrust: 1.0                   # their commands (N^-2)
  position_gain: 0.83             # 1/s, position error -> velocity set-point
  velocity_gain: 2.7              # 1/s, velocity error -> acceleration
  integral_gain: 0.5              # 1/s^2, on the height error's integral (a thrust error; body-fixed ones turn with the spin)
  integral_limit_m: 3.0           # m s (1.5 m/s^2: 15 % of the weight)
  speed_max_mps: [1.0, 0.5]       # horizontal, vertical
  tilt_max_deg: 15.0              # 25 lost LOE 0.9 after a 1.2 m step
  thrust_reserve: 1.25            # capacities below 1.25 x the weight with the faulted pair balanced (LOE >= 0.85):
  opposite_tilt_max_deg: 7.0      # the faulted motor's opposite gives more, the spin axis tilted at most 7 deg
envelope:                         # set-points outside are rejected (companion)
  xy_max_m: 5.0
  z_min_m: 0.3
  z_max_m: 3.0
# reference shaping (both controllers): a step set-point is followed at most this fast
reference_rate_limit: [1.0, 1.0, 0.5, 0.5]   # x, y, z (m/s), psi (rad/s)
integral_limit: 3.0               # |e1| clamp, m s
integral_model_settled: 0.05      # integrate y_m - y once every axis's reference model is within 0.05 m (rad) of r
# and has been for 2 s: the vehicle's own transient after the model's (scenario 1: height dips 10-14 mm
# while it brakes a horizontal step) is not an offset; integrated, it held the vehicle 2-5 mm high
integral_hold_s: 2.0
detect_threshold: 0.1             # STATUSTEXT "FDD: motor i LOE g" above this
clear_threshold: 0.05             # and "cleared" below this
