# Model uncertainty without a fault: how far
# each controller tracks scenario 1's references when the vehicle is not the nominal one, on both
# plants. 2 plants x 4 delta A x 3 masses x 3 thrust gains x 3 seeds = 216 cases, each flown by
# afttcs and mrac (in process: the mavlink transport varies only delta A and the plant).
name: uncertainty
description: scenario 1's references, no fault, over plant, delta A, mass and thrust gain
scenario: scenario1
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1]
  loe: [0.0]
  onset_s: [10.0]
  delta_a: [-0.6, -0.4, 0.0, 0.3]
  seed: [0, 1, 2]
  mass_scale: [0.8, 1.0, 1.3]
  thrust_gain_scale: [0.8, 1.0, 1.2]
  plant: [linear, nonlinear]
