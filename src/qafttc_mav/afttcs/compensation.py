"""Fault compensation: eq. 50-51.

Eq. 51 adds f-hat = Gamma-hat u to the nominal law. The exact form of the same idea
(docs/design-choices.md, "Eq. 51: the exact form"): the faulty motor delivers (1 - gamma) u, so commanding u_nom / (1 - gamma-hat) makes
it deliver u_nom when gamma-hat = gamma. gamma-hat is read as the fault monitor reads it: a
thrust deficit c common to every motor and each motor's loss l_i relative to it, so the
command is u_nom / ((1 - c)(1 - l_i)) (docs/design-choices.md, "Eq. 51"). Each of c and l_i
below ``deadband`` counts as 0, so estimator noise on healthy motors does not move them, and the
total loss compensated is at most ``gamma_max`` (a motor with gamma near 1 cannot be
compensated by dividing).

It is compiled in the law (afttcs/kernels.limited); its numpy form is tests/reference/controller.py.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CompensationConfig:
    gamma_max: float
    deadband: float

    def validate(self) -> None:
        if not 0 < self.gamma_max < 1:
            raise ValueError("gamma_max", "must be within (0, 1)")
        if not 0 <= self.deadband < self.gamma_max:
            raise ValueError("deadband", "must be within [0, gamma_max)")
