# A quick campaign: 4 motors x 2 LOE x 2 seeds = 16 cases, each flown by afttcs and mrac,
# with their fault-free twins (one per controller and seed). Under a minute on 2 cores.
name: smoke
description: hover with one motor fault at 8 s, every motor, two magnitudes, two seeds
scenario: hover          # base scenario: references, duration, start
duration_s: 14.0
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1, 2, 3, 4]
  loe: [0.2, 0.5]
  onset_s: [8.0]
  delta_a: [0.0]
  seed: [0, 1]
