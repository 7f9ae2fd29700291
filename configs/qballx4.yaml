# Quanser QBall-X4 parameters (SI units, names carry the unit).
# Sources: Zhong et al. (the paper, eq. 1-6) and the Concordia NAV-Lab QBall-X4 figures (m, K, omega, L, I;
# docs/design-choices.md, "Vehicle figures we chose"). Values marked "chosen" are ours; the reason is given.
vehicle:
  mass_kg: 1.4                  # Quanser / Concordia
  gravity_mps2: 9.81
  arm_length_m: 0.2             # L, Concordia
  ixx_kgm2: 0.03                # Concordia
  iyy_kgm2: 0.03                # Concordia
  izz_kgm2: 0.04                # Concordia
  thrust_gain_n: 120.0          # K, N per unit PWM input (Quanser)
  motor_bandwidth_radps: 15.0   # omega (Quanser)
  # chosen: drag-to-thrust moment ratio of a 10-inch fixed-pitch propeller (~0.01-0.03 m)
  yaw_moment_coeff_m: 0.02
  # chosen: full-scale PWM input; hover needs m g /(4 K) = 0.0286, i.e. 48 % of full scale
  # (thrust-to-weight 2.1, typical of a quadrotor), so a motor with LOE 0.40 (the paper's worst
  # single fault) holds hover at 79 % and keeps a margin to manoeuvre.
  pwm_input_max: 0.06
  thrust_max_n: 7.2             # F-bar = K * u_max (chosen consistent with u_max)
  # chosen: thrust-rate limits of eq. 6. An unsaturated motor step of the full range gives
  # K*omega*u_max = 90 N/s initially; the ESC/propeller spin-up limits it to 40 N/s, spin-down
  # (no active braking) to 30 N/s.
  thrust_rate_min_nps: -30.0
  thrust_rate_max_nps: 40.0
  # chosen, small as Assumption 1 says (Xu and Ozguner 2006 use 0.01 order of magnitude)
  drag_translational_nspm: [0.012, 0.012, 0.012]
  drag_rotational: [0.012, 0.012, 0.012]
  control_rate_hz: 50.0         # the paper's sampling rate (eq. 12)
  physics_substeps: 4           # RK4 at 5 ms, a divisor of the 20 ms control period
  crash_speed_mps: 2.0          # chosen: touch-down faster than this breaks the airframe
  crash_tilt_rad: 1.3           # chosen: beyond ~75 deg tilt the vehicle is lost
rotor:                          # plant: rigid_body only (vehicle/rigid_plant.py); not published for the QBall-X4
  # chosen: a 10-inch propeller (~14 g, tapered blade: ~0.6 of a rod's m D^2/12 = 7.5e-5) plus
  # hub and outrunner bell (~30 g at ~14 mm: 6e-6); kg m^2 about the spin axis
  inertia_kgm2: 5.0e-5
  # chosen: F = k_T Omega^2 with an APC 10x4.7 static thrust coefficient C_T ~ 0.11
  # (k_T = C_T rho D^4 / (4 pi^2) = 1.4e-5 N s^2): hover 3.43 N at Omega ~ 495 rad/s (4700 rpm)
  thrust_coeff_nps2: 1.4e-5
  # chosen: an idle ESC's rotor speed (~1000 rpm), the floor of Omega in the spin-up reaction
  # torque J_r F' / (2 k_T Omega), which eq. 5's thrust-first motor leaves unbounded at F = 0
  speed_min_radps: 100.0
noise:                          # chosen: a motion-capture system (OptiTrack class) at 50 Hz
  position_m: 0.002
  velocity_mps: 0.01
  attitude_rad: 0.003
  rate_radps: 0.01
home:                           # Concordia University, Montreal
  lat_deg: 45.4972
  lon_deg: -73.5789
  alt_m: 30.0
battery:                        # telemetry only (BATTERY_STATUS, SYS_STATUS); model in model/battery.py
  capacity_mah: 2500.0          # a 3S 2500 mAh LiPo, as the QBall-X4 flies
  cells: 3
  v_full_per_cell: 4.2
  v_empty_per_cell: 3.5
  internal_resistance_ohm: 0.03
  rotor_disc_area_m2: 0.0507    # chosen: 10-inch propellers
  air_density_kgpm3: 1.225
  propulsion_efficiency: 0.5    # chosen: figure of merit x motor/ESC efficiency; hover ~140 W, ~12 min
  avionics_w: 5.0
  low_remaining: 0.2            # pre-arm: arming refused below 20 %
