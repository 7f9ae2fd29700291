name: hover
description: Hover at 1 m with a 0.5 m altitude step and one fault (gamma2 = 0.30 at 6 s); a short smoke-test flight.
duration_s: 14.0
plant: nonlinear
delta_a: 0.0
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {t_s: 2.0, z: 1.5}
faults:
  - {t_s: 6.0, motor: 2, loe: 0.30}
