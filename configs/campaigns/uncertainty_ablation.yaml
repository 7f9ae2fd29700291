# The uncertainty campaign's grid (uncertainty.yaml) at seed 0, flown by every controller kind:
# what integral action, the RBFNN and the fault compensation each change (README, "Model
# uncertainty without a fault"). 72 cases x 5 controllers = 360 flights.
name: uncertainty_ablation
description: the uncertainty campaign (seed 0) flown by every controller kind, for what each addition changes
scenario: scenario1
controllers: [afttcs, afttcs-no-integral, afttcs-no-rbfnn, afttcs-no-compensation, mrac]
sampling: grid
axes:
  motor: [1]
  loe: [0.0]
  onset_s: [10.0]
  delta_a: [-0.6, -0.4, 0.0, 0.3]
  seed: [0]
  mass_scale: [0.8, 1.0, 1.3]
  thrust_gain_scale: [0.8, 1.0, 1.2]
  plant: [linear, nonlinear]
