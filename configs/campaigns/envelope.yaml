# The fault-tolerance envelope of a scenario-2-like flight (the paper's scenario 2 references,
# cut to 30 s): every motor alone and two adjacent pairs together (1+3, 2+4: motors 1, 2 are
# the pitch pair, 3, 4 the roll pair), LOE 0.05-0.8, three onsets, delta A 0 / -0.2 / -0.4
# (the paper's uncertainty range), three seeds.
# 6 motor sets x 9 LOE x 3 onsets x 3 delta A x 3 seeds = 1458 cases, x 2 controllers.
name: envelope
description: scenario-2-like envelope over motors, LOE, onset, uncertainty and seeds
scenario: scenario2
duration_s: 30.0
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1, 2, 3, 4, [1, 3], [2, 4]]
  loe: [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
  onset_s: [8.0, 14.0, 20.0]
  delta_a: [0.0, -0.2, -0.4]
  seed: [0, 1, 2]
