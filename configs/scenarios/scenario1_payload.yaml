name: scenario1_payload
description: >
  Scenario 1's references (square waves in x, y and z; no fault) on a vehicle that is not the
  nominal one in a way a user can name: a payload makes it 1.3 times as heavy and every motor
  gives 0.9 times its nominal thrust (src/qafttc_mav/uncertainty.py). Hover then needs
  1.3 / 0.9 = 1.44 times the nominal command, which the controller, designed for the nominal
  vehicle, must find by itself.
duration_s: 80.0
plant: nonlinear
initial_position_m: [0.0, 0.0, 1.0]
uncertainty:
  mass_scale: 1.3
  thrust_gain_scale: 0.9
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
