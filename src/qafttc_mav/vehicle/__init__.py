"""The truth model: nonlinear QBall-X4 (eq. 1-2), motors (eq. 5-6), faults (eq. 8), plant.

Only the SITL and the in-process simulator import this package; the AFTTCS never does.
"""
