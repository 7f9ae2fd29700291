# The envelope of configs/campaigns/envelope.yaml on the rigid-body plant, LOE up to 1.0: where
# a motor can no longer give a quarter of the weight (LOE above 0.52), afttcs hands over to
# yaw-free flight (docs/design-choices.md, "Losing a motor: yaw given up"); mrac, without an
# FDD, cannot. 6 motor sets x 12 LOE x 3 onsets x 3 delta A x 3 seeds = 1944 cases, x 2
# controllers.
name: envelope_rigid_body
description: scenario-2-like envelope on the rigid-body plant, LOE up to 1.0
scenario: scenario2
duration_s: 30.0
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1, 2, 3, 4, [1, 3], [2, 4]]
  loe: [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0]
  onset_s: [8.0, 14.0, 20.0]
  delta_a: [0.0, -0.2, -0.4]
  seed: [0, 1, 2]
  plant: [rigid_body]
