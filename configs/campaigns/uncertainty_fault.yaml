# Model uncertainty with a fault: uncertainty.yaml's grid with one motor at LOE 0.3 from 10 s,
# each motor in turn. 2 plants x 4 delta A x 3 masses x 3 thrust gains x 3 seeds x 4 motors = 864
# cases, each flown by afttcs and mrac, with their fault-free twins (about 25 min on 2 cores).
name: uncertainty_fault
description: scenario 1's references, one motor at LOE 0.3 from 10 s, over plant, delta A, mass and thrust gain
scenario: scenario1
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1, 2, 3, 4]
  loe: [0.3]
  onset_s: [10.0]
  delta_a: [-0.6, -0.4, 0.0, 0.3]
  seed: [0, 1, 2]
  mass_scale: [0.8, 1.0, 1.3]
  thrust_gain_scale: [0.8, 1.0, 1.2]
  plant: [linear, nonlinear]
