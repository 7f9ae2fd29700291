name: large_setpoints_fault
description: >
  Issue 7's large set-point flight, with motor 2 at LOE 0.3 from 8 s:
  hover at 1 m, a 4.3 m diagonal climb to (3, -2, 2.5) m at 2 s, a 7.3 m move to (-3, 2, 1) m at
  14 s, a 1.5 rad yaw at 24 s. Outside the paper's flights, inside the envelope
  (|x|, |y| <= 5 m, 0.3 <= z <= 3 m, any yaw).
duration_s: 40.0
plant: nonlinear
delta_a: 0.0
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {t_s: 2.0, x: 3.0, y: -2.0, z: 2.5}
    - {t_s: 14.0, x: -3.0, y: 2.0, z: 1.0}
    - {t_s: 24.0, psi: 1.5}
faults:
  - {t_s: 8.0, motor: 2, loe: 0.3}
