name: scenario3
description: >
  Paper section 4.3: model uncertainty delta A = -30 % A and actuator faults: gamma1 = 0.20 at
  t = 15 s, gamma4 = 0.30 at t = 40 s, gamma1 worsens to 0.36 at t = 60 s. References are our
  choice (the paper's figures are not in its text): unit square waves on x and y, 0.5 m on z.
duration_s: 100.0
plant: nonlinear
delta_a: -0.3
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {t_s: 3.0, x: 1.0}
    - {t_s: 6.0, y: 1.0}
    - {t_s: 9.0, z: 1.5}
    - {t_s: 25.0, x: 0.0}
    - {t_s: 30.0, y: 0.0}
    - {t_s: 33.0, z: 1.0}
    - {t_s: 48.0, x: 1.0}
    - {t_s: 52.0, y: 1.0}
    - {t_s: 55.0, z: 1.5}
    - {t_s: 70.0, x: 0.0}
    - {t_s: 75.0, y: 0.0}
    - {t_s: 80.0, z: 1.0}
faults:
  - {t_s: 15.0, motor: 1, loe: 0.20}
  - {t_s: 40.0, motor: 4, loe: 0.30}
  - {t_s: 60.0, motor: 1, loe: 0.36}
