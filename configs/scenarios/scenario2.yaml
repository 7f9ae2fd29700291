name: scenario2
description: >
  Paper section 4.2: trajectory tracking with actuator faults. gamma1 = 0.25 and gamma3 = 0.30 at
  t = 25 s, gamma4 = 0.40 at t = 50 s, no model uncertainty. The paper's reference figures are not
  in its text: we chose unit square-wave steps on x and y and a 0.5 m altitude step, timed so that
  the vehicle is settled when each fault hits.
duration_s: 100.0
plant: nonlinear
delta_a: 0.0
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {t_s: 5.0, x: 1.0}
    - {t_s: 10.0, y: 1.0}
    - {t_s: 15.0, z: 1.5}
    - {t_s: 35.0, x: 0.0}
    - {t_s: 40.0, y: 0.0}
    - {t_s: 45.0, z: 1.0}
    - {t_s: 60.0, x: 1.0}
    - {t_s: 65.0, y: 1.0}
    - {t_s: 70.0, z: 1.5}
    - {t_s: 80.0, x: 0.0}
    - {t_s: 85.0, y: 0.0}
    - {t_s: 90.0, z: 1.0}
faults:
  - {t_s: 25.0, motor: 1, loe: 0.25}
  - {t_s: 25.0, motor: 3, loe: 0.30}
  - {t_s: 50.0, motor: 4, loe: 0.40}
