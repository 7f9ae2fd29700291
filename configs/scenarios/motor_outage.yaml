name: motor_outage
description: >
  The MAV_CMD_INJECT_FAILURE variant: over MAVLink the faults are sent as FAILURE_UNIT_SYSTEM_MOTOR
  commands (FAILURE_TYPE_OFF -> gamma = 1, FAILURE_TYPE_OK -> gamma = 0) instead of PARAM_SET.
  Motor 2 cuts out for 0.2 s in hover at 1.5 m and comes back, as a loose connector would. A
  permanent total failure of one rotor cannot be flown by either controller (the paper treats
  partial LOE only), so the outage is short.
duration_s: 12.0
plant: nonlinear
delta_a: 0.0
initial_position_m: [0.0, 0.0, 1.5]
reference:
  initial: [0.0, 0.0, 1.5, 0.0]
faults:
  - {t_s: 4.0, motor: 2, loe: 1.0}
  - {t_s: 4.2, motor: 2, loe: 0.0}
fault_injection: command
