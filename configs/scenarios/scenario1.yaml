name: scenario1
description: >
  Paper section 4.1: trajectory tracking with model uncertainty delta A = -40 % A, no fault.
  Square-wave references of different amplitudes (the paper's figure is not in its text; these are
  our choice): altitude steps of 0.5 m and 1.0 m, x steps of 1.0 m and 1.5 m, y steps of 0.8 m and
  1.2 m. The nonlinear plant realises delta A through the inertias, the motor bandwidth and the
  tilt coupling (see qafttc_mav/vehicle/plant.py); plant: linear applies it exactly.
duration_s: 80.0
plant: nonlinear
delta_a: -0.4
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {t_s: 5.0, z: 1.5}
    - {t_s: 10.0, x: 1.0}
    - {t_s: 15.0, z: 1.0}
    - {t_s: 20.0, y: 0.8}
    - {t_s: 25.0, z: 2.0}
    - {t_s: 30.0, x: 0.0}
    - {t_s: 35.0, z: 1.0}
    - {t_s: 40.0, y: 0.0}
    - {t_s: 45.0, x: -1.5}
    - {t_s: 55.0, y: -1.2}
    - {t_s: 60.0, x: 0.0}
    - {t_s: 70.0, y: 0.0}
