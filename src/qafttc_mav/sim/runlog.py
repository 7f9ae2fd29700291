"""The record of one closed-loop run (in-process or over MAVLink): arrays per control step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..events import FddEvent


@dataclass
class RunLog:
    controller: str
    t: np.ndarray             # (N,) s
    r: np.ndarray             # (N, 4) reference x, y, z, psi
    x: np.ndarray             # (N, 16) true state x_a at t (z-up)
    u: np.ndarray             # (N, 4) commanded PWM inputs
    gamma: np.ndarray         # (N, 4) true LOE
    gamma_hat: np.ndarray     # (N, 4) the FDD's LOE per motor (NaN for mrac)
    crashed: bool = False
    crash_time_s: float | None = None
    crash_reason: str = ""
    fault_onsets: list[tuple[float, int, float]] = field(default_factory=list)  # (t, motor, loe)
    pwm_max: float = 0.05
    flight_wall_s: float | None = None   # wall time of the flight itself (MAVLink runs)
    # the fault monitor's events as the controller reported them
    detections: list[FddEvent] = field(default_factory=list)
    # (N,) hover thrust over the maximum as the FDD estimates it (NaN for mrac; None: not recorded)
    thrust_margin: np.ndarray | None = None
    # (N, rows) the RBFNN's model error Delta-hat on its output rows for the period from t (NaN
    # without a network) and the truth's (model/model_error.py); None: not recorded (MAVLink
    # runs: the wire carries no true thrust)
    delta_hat: np.ndarray | None = None
    delta_true: np.ndarray | None = None

    @property
    def pwm_us(self) -> np.ndarray:
        return 1000.0 + 1000.0 * np.clip(self.u / self.pwm_max, 0.0, 1.0)


class RunRecorder:
    """Collects rows step by step, then freezes them into a RunLog."""

    def __init__(self, controller: str, n_steps: int, pwm_max: float, n_delta: int = 0):
        self.controller = controller
        self.pwm_max = pwm_max
        self.t = np.zeros(n_steps)
        self.r = np.zeros((n_steps, 4))
        self.x = np.zeros((n_steps, 16))
        self.u = np.zeros((n_steps, 4))
        self.gamma = np.zeros((n_steps, 4))
        self.gamma_hat = np.full((n_steps, 4), np.nan)
        self.thrust_margin = np.full(n_steps, np.nan)
        self.delta_hat = np.full((n_steps, n_delta), np.nan)
        self.k = 0

    def add(self, t, r, x, u, gamma, gamma_hat, thrust_margin=None, delta_hat=None) -> None:
        k = self.k
        self.t[k] = t
        self.r[k] = r
        self.x[k] = x
        self.u[k] = u
        self.gamma[k] = gamma
        if gamma_hat is not None:
            self.gamma_hat[k] = gamma_hat
        if thrust_margin is not None:
            self.thrust_margin[k] = thrust_margin
        if delta_hat is not None:
            self.delta_hat[k] = delta_hat
        self.k += 1

    def finish(self, crashed=False, crash_time_s=None, crash_reason="", fault_onsets=(),
               detections=(), delta_true=None) -> RunLog:
        k = self.k
        return RunLog(self.controller, self.t[:k], self.r[:k], self.x[:k], self.u[:k],
                      self.gamma[:k], self.gamma_hat[:k], crashed, crash_time_s, crash_reason,
                      list(fault_onsets), self.pwm_max, detections=list(detections),
                      thrust_margin=self.thrust_margin[:k], delta_hat=self.delta_hat[:k],
                      delta_true=delta_true)

