name: motor_loss
description: >
  A motor loss beyond the yaw-balanced envelope on the rigid-body plant (issue 17): hover at
  1.5 m, motor 1 at LOE 0.7 from 5 s (it can give 2.2 N of the 3.4 N a quarter of the weight
  needs), then a 1.1 m move to (1, 0.5, 1.5) m at 20 s and back over home at 35 s. afttcs hands
  over to the relaxed hover (yaw given up: the vehicle spins at about 8.5 rad/s) and keeps
  position; mrac, without an FDD, cannot.
duration_s: 50.0
plant: rigid_body
delta_a: 0.0
initial_position_m: [0.0, 0.0, 1.5]
reference:
  initial: [0.0, 0.0, 1.5, 0.0]
  steps:
    - {t_s: 20.0, x: 1.0, y: 0.5}
    - {t_s: 35.0, x: 0.0, y: 0.0}
faults:
  - {t_s: 5.0, motor: 1, loe: 0.7}
