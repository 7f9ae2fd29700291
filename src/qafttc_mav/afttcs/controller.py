"""The two tracking controllers, built from the nominal model only.

``afttcs`` (the paper's proposed system): ATSKF state and fault estimates (eq. 12-29) -> MRAC with
integral action (eq. 30-34, 41-44) -> reference model modified by the RBFNN (eq. 37-40, 43) ->
fault compensation u = u_nom / (1 - gamma-hat) (eq. 50-51).

``mrac`` (the paper's "normal controller", conventional MRAC): the *same* LQR weights, feedforward
gain K_2, adaptive laws (rates, dead zone, projection), state estimator (the same ATSKF, used for
its state estimate only), noise and limits, but it lacks exactly the three things the paper's
conclusion names: (1) no integral action (state x_a, 16 entries, no e1), (2) no RBFNN (reference
model unmodified), (3) no fault compensation (gamma-hat is not used, and not reported).

Both controllers work in deviations from the nominal hover trim u0 = m g / (4 K): the commanded
PWM input is u = u0 + K-hat_1 x + K-hat_2 r (eq. 34), then clipped to [0, u_max].
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from time import perf_counter

import numpy as np
from scipy.signal import cont2discrete

from ..config import REPO_CONFIGS, from_mapping, load_yaml
from ..model.linear import actuator_model, discretize, fault_input_matrix, tracking_model
from ..params import VehicleParams
from ..statevec import IF, NA, NP, NY, OUTPUT_INDEX
from .atskf import ATSKF, ATSKFConfig
from .compensation import CompensationConfig, compensate
from .kernels import advance, mrac_step, rbfnn_step
from .mrac import (AdaptationConfig, AdaptiveGains, equilibrium_feedforward, lqr_gain,
                   lyapunov_P, reference_model)
from .rbfnn import RBFNN, RBFNNConfig

DEFAULT_CONTROLLER_CONFIG = REPO_CONFIGS / "afttcs.yaml"
CONTROLLER_KINDS = ("afttcs", "mrac")


@dataclass(frozen=True)
class LQRConfig:
    """Weights of the LQR that designs the reference model (A_m = A_0 - B K_lqr)."""

    q_state: tuple[float, ...]      # 16 entries, x_a ordering
    q_integral: tuple[float, ...]   # 4 entries, e1 (x, y, z, psi)
    r_input: float

    def validate(self) -> None:
        if len(self.q_state) != NA:
            raise ValueError("q_state", f"must have {NA} entries")
        if len(self.q_integral) != NY:
            raise ValueError("q_integral", f"must have {NY} entries")
        for name in ("q_state", "q_integral"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(name, "weights must be >= 0")
        if self.r_input <= 0:
            raise ValueError("r_input", "must be > 0")


@dataclass(frozen=True)
class ControllerConfig:
    lqr: LQRConfig
    adaptation: AdaptationConfig
    atskf: ATSKFConfig
    rbfnn: RBFNNConfig
    compensation: CompensationConfig
    reference_rate_limit: tuple[float, float, float, float]  # shaping of r: x, y, z (m/s), psi (rad/s)
    integral_limit: float           # |e1| clamp (anti wind-up), m s
    detect_threshold: float         # gamma-hat above this: fault detected (STATUSTEXT)
    clear_threshold: float          # gamma-hat below this: fault cleared

    def validate(self) -> None:
        if len(self.reference_rate_limit) != 4 or any(v <= 0 for v in self.reference_rate_limit):
            raise ValueError("reference_rate_limit", "must be 4 entries > 0")
        if self.integral_limit <= 0:
            raise ValueError("integral_limit", "must be > 0")
        if not 0 < self.clear_threshold < self.detect_threshold < 1:
            raise ValueError("detect_threshold", "need 0 < clear_threshold < detect_threshold < 1")


def load_controller_config(path: str | Path = DEFAULT_CONTROLLER_CONFIG) -> ControllerConfig:
    return from_mapping(ControllerConfig, load_yaml(path), path)


@dataclass(frozen=True)
class Design:
    """Everything computed once from the nominal model (shared by a controller's instances)."""

    kind: str
    A0: np.ndarray
    B: np.ndarray
    Br: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    Am: np.ndarray
    Bm: np.ndarray
    P: np.ndarray
    Amd: np.ndarray     # ZOH of the reference model, input [r; modification]
    Bmd: np.ndarray
    Ad: np.ndarray      # ZOH of eq. 7 for the ATSKF (eq. 12)
    Bd: np.ndarray
    Cy: np.ndarray      # measurement matrix of the ATSKF (x_p measured)


def design(p: VehicleParams, cfg: ControllerConfig, kind: str) -> Design:
    """LQR reference model (eq. 32-33), feedforward K_2, Lyapunov P (eq. 44), discretisations."""
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}")
    act = actuator_model(p)
    R = cfg.lqr.r_input * np.eye(4)
    if kind == "mrac":
        A0, B, Br = act.A, act.B, np.zeros((NA, NY))
        K1 = -lqr_gain(A0, B, np.diag(cfg.lqr.q_state), R)
    else:
        tm = tracking_model(act)
        A0, B, Br = tm.A0, tm.B, tm.Br
        K1 = -lqr_gain(A0, B, np.diag(cfg.lqr.q_state + cfg.lqr.q_integral), R)
    K2 = equilibrium_feedforward(K1)
    Am, Bm = reference_model(A0, B, Br, K1, K2)
    n = Am.shape[0]
    P = lyapunov_P(Am, cfg.adaptation.lyapunov_q * np.eye(n))
    Amd, Bmd, *_ = cont2discrete((Am, np.hstack([Bm, np.eye(n)]), np.eye(n), np.zeros((n, NY + n))),
                                 p.dt_s, method="zoh")
    Ad, Bd = discretize(act.A, act.B, p.dt_s)
    Cy = np.zeros((NP, NA))
    Cy[:, :NP] = np.eye(NP)
    c = np.ascontiguousarray       # the compiled kernels want C-ordered arrays
    return Design(kind, c(A0), c(B), c(Br), c(K1), c(K2), c(Am), c(Bm), c(P), c(Amd), c(Bmd),
                  c(Ad), c(Bd), c(Cy))


@dataclass
class StepInfo:
    """What one control step produced (for logs, telemetry and MAVLink)."""

    u: np.ndarray                  # commanded PWM inputs, total (trim included), [0, u_max]
    gamma_hat: np.ndarray | None   # ATSKF LOE estimates (None for mrac)
    x_hat: np.ndarray              # estimated x_a (absolute thrusts)
    model_error: float             # |e|
    rbfnn_applied: bool
    events: tuple[str, ...]        # detection / clearing messages


class TrackingController:
    """One controller instance; call :meth:`step` once per control period."""

    def __init__(self, p: VehicleParams, cfg: ControllerConfig, kind: str,
                 y0: np.ndarray, d: Design | None = None):
        self.p, self.cfg, self.kind = p, cfg, kind
        self.d = d if d is not None else design(p, cfg, kind)
        self.dt = p.dt_s
        self.u0 = p.hover_input
        self.F0 = p.hover_thrust_n
        self.gains = AdaptiveGains(self.d.K1, self.d.K2, self.d.B, self.d.P, cfg.adaptation)
        self.integral = kind == "afttcs"
        self.n = self.d.Am.shape[0]
        self.rbfnn = RBFNN(cfg.rbfnn, self.n) if self.integral else None
        x0 = np.zeros(NA)
        x0[:NP] = y0
        self.filter = ATSKF(self.d.Ad, self.d.Bd, self.d.Cy, cfg.atskf, x0=x0)
        self.e1 = np.zeros(NY)
        self.xm = self._plant_vector(x0)
        self.u_prev: np.ndarray | None = None
        self.detected = np.zeros(4, dtype=bool)
        self.steps = 0
        self.r_shaped: np.ndarray | None = None
        self.timing: dict[str, list[float]] | None = None   # set to {} to time ATSKF/MRAC/RBFNN
        self._r_step = np.array(cfg.reference_rate_limit) * self.dt
        self._out_idx = np.array(OUTPUT_INDEX)
        self._zeros = np.zeros(self.n)
        self.use_kernel = True           # False: the numpy reference implementation

    def _plant_vector(self, xa_dev: np.ndarray) -> np.ndarray:
        return np.concatenate([xa_dev, self.e1]) if self.integral else xa_dev.copy()

    def step(self, y: np.ndarray, r: np.ndarray) -> StepInfo:
        """Measurement ``y`` (12-state x_p of eq. 4) at step k, reference ``r`` = [x, y, z, psi]."""
        tm = self.timing
        t0 = perf_counter() if tm is not None else 0.0
        y = np.asarray(y, dtype=float)
        r = self._shape(np.asarray(r, dtype=float))
        if self.u_prev is not None:
            E = fault_input_matrix(self.d.Bd, self.u_prev)
            self.filter.step(self.u_prev - self.u0, y, E)
        xa = self.filter.x                                        # eq. 28, deviation thrusts
        if tm is not None:
            t1 = perf_counter()
            tm.setdefault("atskf", []).append(t1 - t0)
        x = self._plant_vector(xa)
        e = self.xm - x                                           # model tracking error
        if self.use_kernel:
            g = self.gains
            u, g.active = mrac_step(e, x, r, g.P, g.BtP, g.K1, g.K2, g._lo1, g._hi1, g._lo2,
                                    g._hi2, g.cfg.rate_k1, g.cfg.rate_k2, g.cfg.dead_zone,
                                    self.dt, self.u0)             # eq. 41-42, 34
        else:
            self.gains.update(e, x, r, self.dt)                   # eq. 41-42
            u = self.u0 + self.gains.K1 @ x + self.gains.K2 @ r   # eq. 34
        mod = self._zeros
        applied = False
        if tm is not None:
            t2 = perf_counter()
        if self.rbfnn is not None:
            nn = self.rbfnn
            if self.use_kernel:
                mod, applied = rbfnn_step(x, e, self.d.P, nn.centers, nn._cc, nn.in_idx,
                                          nn.in_scale, nn.out_idx, nn.W, nn._inv2b2, nn.cfg.tau,
                                          nn.cfg.w_max, nn.cfg.threshold, self.n,
                                          self.gains.active, self.dt)
                nn.applied = applied
            else:
                mod = nn.modification(x)                          # eq. 37-40
                if self.gains.active:                             # same dead zone as eq. 41-42
                    nn.update(e, self.d.P, self.dt)               # eq. 43
                applied = nn.applied
        if tm is not None:
            t3 = perf_counter()
            tm.setdefault("rbfnn", []).append(t3 - t2)
        gamma_hat = self.filter.gamma.copy()
        if self.use_kernel:
            cc = self.cfg.compensation
            u, self.xm, self.e1 = advance(u, gamma_hat, self.kind == "afttcs", cc.gamma_max,
                                          cc.deadband, self.p.pwm_input_max, self.d.Amd,
                                          self.d.Bmd, self.xm, r, mod, self.e1,
                                          xa[self._out_idx], self.integral, self.dt,
                                          self.cfg.integral_limit)
        else:
            if self.kind == "afttcs":
                u = compensate(u, gamma_hat, self.cfg.compensation)  # eq. 51
            u = np.minimum(np.maximum(u, 0.0), self.p.pwm_input_max)
            # the reference model (eq. 32 / 37) and the integral of the tracking error (eq. 30)
            self.xm = self.d.Amd @ self.xm + self.d.Bmd @ np.concatenate([r, mod])
            if self.integral:
                lim = self.cfg.integral_limit
                self.e1 = np.minimum(np.maximum(self.e1 + self.dt * (r - xa[self._out_idx]), -lim),
                                     lim)
        self.u_prev = u
        self.steps += 1
        if tm is not None:
            # MRAC: adaptive laws, control law, compensation, reference model, integral state
            tm.setdefault("mrac", []).append(perf_counter() - t3 + (t2 - t1))
            tm.setdefault("total", []).append(perf_counter() - t0)
        events = self._detections(gamma_hat) if self.kind == "afttcs" else ()
        x_abs = xa.copy()
        x_abs[IF] += self.F0
        return StepInfo(u, gamma_hat if self.kind == "afttcs" else None, x_abs,
                        float(np.sqrt(e @ e)), applied, events)

    def _shape(self, r: np.ndarray) -> np.ndarray:
        """Reference shaping: the commanded reference moves towards ``r`` at no more than
        ``reference_rate_limit`` (as PX4's and ArduPilot's position controllers shape a step
        set-point), so a square wave does not turn into a bang-bang input. Same for both
        controllers."""
        if self.r_shaped is None:
            self.r_shaped = r.copy()
        else:
            d = np.minimum(np.maximum(r - self.r_shaped, -self._r_step), self._r_step)
            self.r_shaped = self.r_shaped + d
        return self.r_shaped.copy()

    def _detections(self, g: np.ndarray) -> tuple[str, ...]:
        events = []
        for i in range(4):
            if not self.detected[i] and g[i] > self.cfg.detect_threshold:
                self.detected[i] = True
                events.append(f"FDD: motor {i + 1} LOE {g[i]:.2f}")
            elif self.detected[i] and g[i] < self.cfg.clear_threshold:
                self.detected[i] = False
                events.append(f"FDD: motor {i + 1} fault cleared")
        return tuple(events)
