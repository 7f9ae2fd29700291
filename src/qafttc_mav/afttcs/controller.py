"""The tracking controllers, built from the nominal model only.

``afttcs`` (the paper's proposed system): ATSKF state and fault estimates (eq. 12-29) -> MRAC with
integral action (eq. 30-34, 41-44) -> reference model modified by the RBFNN (eq. 37-40, 43) ->
fault compensation u = u_nom / (1 - gamma-hat) (eq. 50-51).

``mrac`` (the paper's "normal controller", conventional MRAC) is afttcs with exactly the three
additions the paper's conclusion names removed: no integral action, no RBFNN, no fault
compensation. It keeps the *same* proportional feedback (the x_a columns of afttcs's LQR gain),
the same adaptive law, state estimator (the ATSKF), shaping and limits, so the comparison
isolates the three additions. The single-removal ablations ``afttcs-no-integral``,
``afttcs-no-rbfnn`` and ``afttcs-no-compensation`` remove one each.

Both work in deviations from the nominal hover trim u0 = m g / (4 K) and on the heading-frame
tracking error x-tilde = T(psi)^T (x - S r) (heading.py, mrac.py): u = u0 + K-hat_1 x-tilde
(eq. 34 with K-hat_2 = -K-hat_1 S), clipped to [0, u_max].

The algorithm reads once, in :meth:`TrackingController.step` (estimation) and
:meth:`TrackingController._law` (the control law). Its numeric steps go through a :class:`Path`:
``NUMPY`` (these methods, the reference) or ``KERNEL`` (kernels.py, compiled, the same algebra,
tested equal); timing wraps a path from outside (:class:`TimedPath`). On the ``KERNEL`` path a
period whose state arrived after a known input (every period of a flight without lost packets)
is one compiled call instead (fused.py, bit-identical to the step-by-step calls, tested); the
controller's arrays are then views of that call's state buffer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path as FilePath
from time import perf_counter
from typing import Callable

import numpy as np

from ..config import REPO_CONFIGS, from_mapping, load_yaml
from ..model.linear import actuator_model, discretize, fault_input_matrix, tracking_model
from ..model.rigid_body import rigid_body_accel
from ..params import VehicleParams
from ..statevec import (IF, IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ, IZD, NA,
                        NP, NY, OUTPUT_INDEX)
from .atskf import ATSKF, ATSKFConfig
from .atskf_kernel import estimate_step
from .compensation import CompensationConfig, compensate
from . import fused as F
from .heading import PAIRS_X, rotate, to_heading, wrap_angle
from .kernels import control_law_into, heading_model_into, model_terms_into
from .mrac import AdaptationConfig, AdaptiveGains, lqr_gain, lyapunov_P, reference_model
from .rbfnn import RBFNN, RBFNNConfig

DEFAULT_CONTROLLER_CONFIG = REPO_CONFIGS / "afttcs.yaml"
_ACC = (IXD, IYD, IZD, IPHID, ITHD, IPSID)     # the rows eq. 1 gives accelerations for
_POS = (IX, IY, IZ, IPHI, ITH, IPSI)


@dataclass(frozen=True)
class Features:
    """The paper's three additions to conventional MRAC."""

    integral: bool        # eq. 30: the integral of the tracking error as a state
    rbfnn: bool           # eq. 37-40, 43: reference model modified by the RBFNN
    compensation: bool    # eq. 50-51: u / (1 - gamma-hat)


CONTROLLER_FEATURES = {
    "afttcs": Features(True, True, True),
    "mrac": Features(False, False, False),
    "afttcs-no-integral": Features(False, True, True),
    "afttcs-no-rbfnn": Features(True, False, True),
    "afttcs-no-compensation": Features(True, True, False),
}
CONTROLLER_KINDS = tuple(CONTROLLER_FEATURES)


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
class FDDConfig:
    """Where the ATSKF's input model (eq. 10-12) is known to be wrong, Q^x_k is raised for that
    period (eq. 12 lets Q^x vary with k), so the residual goes to the state and not to gamma:

    - a motor whose predicted thrust rate K omega (1 - gamma-hat) u - omega F-hat is beyond
      ``rate_margin`` times its eq. 6 limit is rate-limited, not linear: Q^x of its thrust is
      ``q_thrust_unmodelled`` (N^2) for that period and ``unmodelled_hold_steps`` after;
    - model uncertainty: the entries of A_a that delta A scales (rotational acceleration per
      thrust, tilt coupling, motor bandwidth) are known only within ``uncertainty`` (relative);
      Q^x of the rates they drive gets (uncertainty * |term| * dt)^2, zero in a steady hover, so
      a fault at hover is still seen at once;
    - a period whose applied input is unknown (a lost state without the input history) gets
      ``q_thrust_missing`` on every thrust."""

    rate_margin: float
    q_thrust_unmodelled: float
    unmodelled_hold_steps: int
    uncertainty: float
    q_thrust_missing: float

    def validate(self) -> None:
        if not 0 < self.rate_margin <= 1:
            raise ValueError("rate_margin", "must be within (0, 1]")
        for n in ("q_thrust_unmodelled", "uncertainty", "q_thrust_missing"):
            if getattr(self, n) < 0:
                raise ValueError(n, "must be >= 0")
        if self.unmodelled_hold_steps < 0:
            raise ValueError("unmodelled_hold_steps", "must be >= 0")


@dataclass(frozen=True)
class EnvelopeConfig:
    """The flight envelope set-points must lie in (the companion rejects the rest)."""

    xy_max_m: float
    z_min_m: float
    z_max_m: float

    def validate(self) -> None:
        if self.xy_max_m <= 0:
            raise ValueError("xy_max_m", "must be > 0")
        if not 0 <= self.z_min_m < self.z_max_m:
            raise ValueError("z_min_m", "need 0 <= z_min_m < z_max_m")

    def contains(self, r) -> bool:
        return (abs(r[0]) <= self.xy_max_m and abs(r[1]) <= self.xy_max_m
                and self.z_min_m <= r[2] <= self.z_max_m)


@dataclass(frozen=True)
class ControllerConfig:
    lqr: LQRConfig
    adaptation: AdaptationConfig
    atskf: ATSKFConfig
    fdd: FDDConfig
    rbfnn: RBFNNConfig
    compensation: CompensationConfig
    envelope: EnvelopeConfig
    reference_rate_limit: tuple[float, float, float, float]  # shaping of r: x, y, z (m/s), psi (rad/s)
    integral_limit: float           # |e1| clamp (anti wind-up), m s
    integral_gate: float            # integrate only while |y_m - r| is below this (m, rad)
    detect_threshold: float         # gamma-hat above this: fault detected (STATUSTEXT)
    clear_threshold: float          # gamma-hat below this: fault cleared

    def validate(self) -> None:
        if len(self.reference_rate_limit) != 4 or any(v <= 0 for v in self.reference_rate_limit):
            raise ValueError("reference_rate_limit", "must be 4 entries > 0")
        if self.integral_limit <= 0:
            raise ValueError("integral_limit", "must be > 0")
        if self.integral_gate <= 0:
            raise ValueError("integral_gate", "must be > 0")
        if not 0 < self.clear_threshold < self.detect_threshold < 1:
            raise ValueError("detect_threshold", "need 0 < clear_threshold < detect_threshold < 1")


def load_controller_config(path: str | FilePath = DEFAULT_CONTROLLER_CONFIG) -> ControllerConfig:
    return from_mapping(ControllerConfig, load_yaml(path), path)


@dataclass(frozen=True)
class Design:
    """Everything computed once from the nominal model (shared by a controller's instances)."""

    kind: str
    features: Features
    A0: np.ndarray
    B: np.ndarray
    Br: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    Am: np.ndarray
    Bm: np.ndarray
    P: np.ndarray
    Amd: np.ndarray     # ZOH of the reference model (eq. 32)
    Bmd_mod: np.ndarray  # ZOH input matrix of the RBFNN term (eq. 37)
    Ad: np.ndarray      # ZOH of eq. 7 for the ATSKF (eq. 12), at psi = 0
    Bd: np.ndarray
    Cy: np.ndarray      # measurement matrix of the ATSKF (x_p measured)


def design(p: VehicleParams, cfg: ControllerConfig, kind: str) -> Design:
    """LQR reference model (eq. 32-33), K_2, Lyapunov P (eq. 44), discretisations.

    The proportional gain comes from one LQR on the tracking model with integral action
    (eq. 30); a controller without integral action keeps its x_a columns, so every controller
    has the same proportional feedback."""
    if kind not in CONTROLLER_FEATURES:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}")
    feats = CONTROLLER_FEATURES[kind]
    act = actuator_model(p)
    tm = tracking_model(act)
    R = cfg.lqr.r_input * np.eye(4)
    K1_full = -lqr_gain(tm.A0, tm.B, np.diag(cfg.lqr.q_state + cfg.lqr.q_integral), R)
    if feats.integral:
        A0, B, Br, K1 = tm.A0, tm.B, tm.Br, K1_full
    else:
        A0, B, Br, K1 = act.A, act.B, np.zeros((NA, NY)), K1_full[:, :NA]
    K2 = -K1[:, list(OUTPUT_INDEX)]
    Am, Bm = reference_model(A0, B, Br, K1, K2)
    if np.max(np.linalg.eigvals(Am).real) >= 0:
        raise ValueError(f"{kind}: the reference model A_m is not Hurwitz")
    n = Am.shape[0]
    # eq. 44 on the proportional loop A_a + B K_1[:, x_a], the same P for every controller; with
    # integral action P is that block padded with zeros, so the adaptive laws (eq. 41, 43) see
    # the x_a part of the model error only and the integral gains stay as designed. Solving eq.
    # 44 on the 20-state A_m instead made adaptation raise afttcs's overshoot in scenario 1
    # (x: 0.11 m without adaptation, 0.15 m with it, against mrac's 0.11 -> 0.07 m).
    Am_p = act.A + act.B @ K1[:, :NA]
    P = np.zeros((n, n))
    P[:NA, :NA] = lyapunov_P(Am_p, cfg.adaptation.lyapunov_q * np.eye(NA))
    Amd, Bmd_mod = discretize(Am, np.eye(n), p.dt_s)
    Ad, Bd = discretize(act.A, act.B, p.dt_s)
    Cy = np.zeros((NP, NA))
    Cy[:, :NP] = np.eye(NP)
    c = np.ascontiguousarray       # the compiled kernels want C-ordered arrays
    return Design(kind, feats, c(A0), c(B), c(Br), c(K1), c(K2), c(Am), c(Bm), c(P), c(Amd),
                  c(Bmd_mod), c(Ad), c(Bd), c(Cy))


# ---------------------------------------------------------------------------------------------
# The numeric steps, in two interchangeable paths with one signature each.

def _law_numpy(ctrl, xa, r, gamma_hat):
    return ctrl._law(xa, r, gamma_hat)


def _law_kernel(ctrl, xa, r, gamma_hat):
    g, nn, d, cc = ctrl.gains, ctrl._nn_args, ctrl.d, ctrl.cfg.compensation
    f = ctrl.features
    u, xm = np.empty(4), np.empty(ctrl.n)
    g.active, clipped, applied, e_norm = control_law_into(
        xa, r, ctrl.r_shaped, ctrl._r_step, ctrl.xm, ctrl.e1, ctrl._ramping, ctrl.steps == 0,
        gamma_hat, f.integral,
        ctrl.rbfnn is not None, f.compensation, g.K1, g.lo, g.hi, g.P, g.BtP, g.cfg.rate_k1,
        g.cfg.dead_zone, ctrl.dt, ctrl.u0, g.n_adapt, nn.centers, nn._cc, nn.in_idx,
        nn.in_scale, nn.out_idx, nn.W, nn._inv2b2, nn.cfg.tau, nn.cfg.w_max, nn.cfg.threshold,
        d.Amd, d.Bmd_mod, cc.gamma_max, cc.deadband, ctrl.p.pwm_input_max,
        ctrl.cfg.integral_limit, ctrl.cfg.integral_gate, u, xm)
    ctrl.xm = xm
    g.bound_hits += int(clipped)
    if ctrl.rbfnn is not None:
        ctrl.rbfnn.applied = applied
    return u, e_norm


def _atskf_numpy(flt: ATSKF, u, y, E, A, Q, f):
    flt.use_kernel = False
    flt.step(u, y, E, A, Q, f)


def _atskf_kernel(flt: ATSKF, u, y, E, A, Q, f):
    flt.use_kernel = True
    flt.step(u, y, E, A, Q, f)


def _model_numpy(ctrl, xa, u, known, c, s):
    return ctrl._model_terms(xa, u, known, c, s)


def _model_kernel(ctrl, xa, u, known, c, s):
    Q, f = np.empty((NA, NA)), np.empty(NA)
    model_terms_into(xa, ctrl.filter.gamma, u, ctrl.unmodelled, known, c, s, ctrl._q0,
                     ctrl._fdd_params, Q, f)
    return Q, f


@dataclass(frozen=True)
class Path:
    """One implementation of the per-step numerics."""

    name: str
    model: Callable        # (controller, xa, u, known, c, s) -> (Q, f) the FDD's model terms
    atskf: Callable        # (filter, u, y, E, A, Q, f) -> None        eq. 14-29
    law: Callable          # (controller, xa, r, gamma-hat) -> (u, |e|) eq. 30-44, 37-40, 51


NUMPY = Path("numpy", _model_numpy, _atskf_numpy, _law_numpy)
KERNEL = Path("kernel", _model_kernel, _atskf_kernel, _law_kernel)


class TimedPath:
    """A path whose steps are timed from outside: ``timing[name]`` lists seconds per call."""

    def __init__(self, path: Path, timing: dict[str, list[float]]):
        self.name = path.name
        self.timing = timing
        for step in ("model", "atskf", "law"):
            setattr(self, step, self._timed(step, getattr(path, step)))

    def _timed(self, name: str, fn: Callable) -> Callable:
        series = self.timing.setdefault(name, [])

        def timed(*args):
            t0 = perf_counter()
            out = fn(*args)
            series.append(perf_counter() - t0)
            return out
        return timed


# ---------------------------------------------------------------------------------------------

def _fdd_text(motor: int, gamma_hat: float | None) -> str:
    """An FDD event's text (runlog.parse_detection reads it back): motor 0-based, gamma-hat of
    the detection, None for a clearing."""
    if gamma_hat is None:
        return f"FDD: motor {motor + 1} fault cleared"
    return f"FDD: motor {motor + 1} LOE {gamma_hat:.2f}"


@dataclass
class StepInfo:
    """What one control step produced (for logs, telemetry and MAVLink)."""

    u: np.ndarray                  # commanded PWM inputs, total (trim included), [0, u_max]
    gamma_hat: np.ndarray | None   # ATSKF LOE estimates (None for mrac, which has no FDD)
    x_hat: np.ndarray              # estimated x_a (absolute thrusts, world frame)
    model_error: float             # |e|
    rbfnn_applied: bool
    events: tuple[str, ...]        # detection / clearing messages


class TrackingController:
    """One controller instance; call :meth:`step` once per control period."""

    def __init__(self, p: VehicleParams, cfg: ControllerConfig, kind: str,
                 y0: np.ndarray, d: Design | None = None):
        self.p, self.cfg, self.kind = p, cfg, kind
        self.d = d if d is not None else design(p, cfg, kind)
        self.features = self.d.features
        self.dt = p.dt_s
        self.u0 = p.hover_input
        self.F0 = p.hover_thrust_n
        self.gains = AdaptiveGains(self.d.K1, self.d.B, self.d.P, cfg.adaptation, n_adapt=NA)
        self.n = self.d.Am.shape[0]
        self.pairs = PAIRS_X if self.features.integral else PAIRS_X[:2]
        self.rbfnn = RBFNN(cfg.rbfnn, self.n) if self.features.rbfnn else None
        self._nn_args = self.rbfnn or RBFNN(cfg.rbfnn, self.n)   # the kernel's arguments
        x0 = np.zeros(NA)
        x0[:NP] = y0
        self.filter = ATSKF(self.d.Ad, self.d.Bd, self.d.Cy, cfg.atskf, x0=x0)
        self._xa = self.filter.x                   # the filter's estimate after the last step
        self._q0 = np.array(cfg.atskf.q_state)     # diag Q^x before FDDConfig's raises
        self._fdd_params = self._pack_fdd_params()
        self.e1 = np.zeros(NY)                     # eq. 30's integral, world frame
        self.xm = np.zeros(self.n)                 # reference model, error coordinates, world
        self.u_prev: np.ndarray | None = None
        self.r_shaped: np.ndarray | None = None
        # flags and counts are float64 (0/1, small integers): they live in the fused step's
        # state buffer with the rest of the state
        self._ramping = np.zeros(NY)
        self.detected = np.zeros(4)
        self.announced = np.zeros(4)               # gamma-hat of each motor's last detection
        self.unmodelled = np.zeros(4)              # periods left with a rate-limited motor
        self.steps = 0
        self.path: Path | TimedPath = KERNEL
        self._r_step = np.array(cfg.reference_rate_limit) * self.dt
        self._out = list(OUTPUT_INDEX)
        # the fused step (fused.py): its buffers, built at its first period
        self.fused = self.filter.compiled_ok()     # False: every period step by step
        self._S: F.Buffer | None = None
        self._C: F.Buffer | None = None
        self._packed = False

    # -- the algorithm ---------------------------------------------------------------------
    def step(self, y: np.ndarray, r: np.ndarray, applied=None) -> StepInfo:
        """One control period.

        ``y``: the measured x_p (eq. 4) at this step, world frame. ``r``: the set-point
        [x, y, z, psi]. ``applied``: the PWM inputs the vehicle applied in each period since the
        previous state, oldest first (more than one when states were lost; an entry None where
        that period's input is not known); None means the controller's own last command, once.
        Wrong sizes are a ValueError: the compiled code reads them unchecked."""
        y = np.asarray(y, dtype=float)
        r = np.asarray(r, dtype=float)
        if applied is not None:
            applied = [None if u is None else np.asarray(u, dtype=float) for u in applied]
        if y.shape != (NP,) or r.shape != (NY,) or any(
                u is not None and u.shape != (4,) for u in applied or ()):
            raise ValueError(f"step: y, r and each applied input must have {NP}, {NY} and 4 "
                             f"entries, got {y.shape}, {r.shape} and "
                             f"{[None if u is None else u.shape for u in applied or ()]}")
        if self._fusable():
            u_in = (self.u_prev if applied is None or len(applied) == 0
                    else applied[0] if len(applied) == 1 else None)
            if u_in is not None:                 # the common period: one compiled call
                return self._fused_step(y, r, u_in)
        self._packed = False                     # the step by step path may assign new arrays
        if self.r_shaped is None:
            self.r_shaped = r.copy()
        y = self._unwrap_heading(y)
        self._estimate(y, applied)                                   # eq. 12-29
        xa = self._xa = self.filter.x                                # eq. 28
        gamma_hat = self.filter.gamma.copy()
        u, e_norm = self.path.law(self, xa, r, gamma_hat)            # eq. 30-44, 37-40, 51
        self.u_prev = u
        self.steps += 1
        x_abs = xa.copy()
        x_abs[IF] += self.F0
        if self.kind == "mrac":          # the normal controller has no FDD: no estimates out
            return StepInfo(u, None, x_abs, e_norm, False, ())
        return StepInfo(u, gamma_hat, x_abs, e_norm,
                        bool(self.rbfnn is not None and self.rbfnn.applied),
                        self._detections(gamma_hat))

    # -- the same period in one compiled call (fused.py) -------------------------------------
    def _fused_step(self, y, r, u_in) -> StepInfo:
        if not self._packed:
            self._pack()
        out = np.empty(F.N_OUT)
        F.fused_step(self._S.data, self._S.layout, self._C.data, self._C.layout, y, r, u_in, out)
        applied = out[F.O_APPLIED] != 0.0
        events = self.after_stretch(1, int(out[F.O_CLIPPED]), out[F.O_ACTIVE] != 0.0, applied,
                                    out)
        x_abs = out[F.O_XABS:F.O_XABS + NA]
        e_norm = float(out[F.O_ENORM])
        if self.kind == "mrac":
            return StepInfo(self.u_prev, None, x_abs, e_norm, False, ())
        return StepInfo(self.u_prev, out[F.O_GAMMA:F.O_GAMMA + 4], x_abs, e_norm,
                        bool(self.rbfnn is not None and applied), events)

    def predicted_inputs(self, u: np.ndarray, r: np.ndarray, n: int) -> list[np.ndarray]:
        """The inputs this law would command over the next ``n`` periods if no state came,
        after a :meth:`step` towards reference ``r`` that commanded ``u`` (packetized predictive
        control for a lossy link; not in the paper). The estimate x-hat_k is carried forward
        with the filter's own model (A_k at the predicted heading, B_d, eq. 10's E gamma-hat
        with gamma-hat held, and eq. 1's remainder f_k of :meth:`_model_terms`), each period
        driven by the input before it, and the shaped reference moves on towards ``r`` as
        :meth:`_shape` moves it (:meth:`_shaping_step`). At each predicted state the law is
        eq. 34 with the present gains and e1, then eq. 51 and the input limits (:meth:`_limited`).
        Nothing of the controller changes: the gains, the RBFNN, the reference model and the
        integral adapt only on measured states. Entry j is the input for period k+1+j."""
        if n == 0:
            return []
        xa = np.array(self.filter.x, dtype=float)
        gam = np.array(self.filter.gamma, dtype=float)
        r = np.asarray(r, dtype=float)
        rs = np.array(self.r_shaped if self.r_shaped is not None else r, dtype=float)
        u = np.array(u, dtype=float)
        A, Q, f = np.empty_like(self.d.Ad), np.empty((NA, NA)), np.empty(NA)
        unmodelled = np.array(self.unmodelled, dtype=float)     # (model_terms counts it down)
        out = []
        for _ in range(n):
            c, s = math.cos(xa[IPSI]), math.sin(xa[IPSI])
            heading_model_into(self.d.Ad, c, s, A)
            model_terms_into(xa, gam, u, unmodelled, True, c, s, self._q0, self._fdd_params, Q, f)
            xa = A @ xa + self.d.Bd @ (u - self.u0) + fault_input_matrix(self.d.Bd, u) @ gam + f
            rs = rs + self._shaping_step(r, rs)[1]
            x = self._tracking_error(xa, rs, math.cos(xa[IPSI]), math.sin(xa[IPSI]))
            u = self._limited(self.gains.control(x, self.u0), gam)   # eq. 34, 51, limits
            out.append(u)
        return out

    @staticmethod
    def _events(out: np.ndarray) -> tuple[str, ...]:
        """The texts of :meth:`_detections` from a fused output's event entries."""
        if not out[F.O_NEVENTS]:
            return ()
        ev, g = out[F.O_EVENTS:F.O_EVENTS + 4].tolist(), out[F.O_GAMMA:F.O_GAMMA + 4].tolist()
        return tuple(_fdd_text(i, None if ev[i] < 0 else g[i]) for i in range(4) if ev[i])

    def _fusable(self) -> bool:
        """Whether a period with a known input can take the fused step (not the first period,
        fusing on, the compiled path chosen for the law and for the filter)."""
        return (self.u_prev is not None and self.fused and self.path is KERNEL
                and self.filter.use_kernel)

    # -- the compiled flight loop (sim/loop.py) ---------------------------------------------
    def stretch_args(self) -> tuple | None:
        """The fused step's buffers (state, its layout, constants, their layout) when the next
        period can be fused with the state that arrives after the plant's applied input (see
        :meth:`step`), else None."""
        if not self._fusable():
            return None
        if not self._packed:
            self._pack()
        return self._S.data, self._S.layout, self._C.data, self._C.layout

    def after_stretch(self, periods: int, clipped: int, active: bool, applied: bool,
                      out: np.ndarray) -> tuple[str, ...]:
        """The bookkeeping after ``periods`` fused periods (one from :meth:`_fused_step`, or a
        stretch of the compiled loop; ``out``: the last one's output); returns its event
        texts."""
        self.u_prev = out[F.O_U:F.O_U + 4]
        self.steps += periods
        self.gains.active = active
        self.gains.bound_hits += clipped
        if self.rbfnn is not None:
            self.rbfnn.applied = applied
        return () if self.kind == "mrac" else self._events(out)

    def _state_slots(self) -> list[tuple[object, str]]:
        """(object, attribute) of each slot of the fused step's state buffer, in F.S_* order."""
        flt = self.filter
        return [(flt, "x_bar"), (flt, "gamma"), (flt, "Px"), (flt, "Pg"), (flt, "V"), (flt, "r"),
                (flt, "S"), (flt, "K_x"), (flt, "K_gamma"), (self, "_xa"), (self, "xm"),
                (self, "e1"), (self, "r_shaped"), (self, "_ramping"), (self.gains, "K1"),
                (self._nn_args, "W"), (self, "unmodelled"), (self, "detected"),
                (self, "announced")]

    def _pack(self) -> None:
        """Copy the state into the fused step's buffer and make the attributes its views (after
        the first period, and again after any period taken step by step, which may have
        assigned new arrays)."""
        slots = self._state_slots()
        if self._S is None:
            self._S = F.Buffer([np.shape(getattr(o, a)) for o, a in slots])
            self._C = self._constants()
        for i, (o, a) in enumerate(slots):
            v = self._S.view(i)
            v[...] = getattr(o, a)
            setattr(o, a, v)
        self._packed = True

    def _constants(self) -> F.Buffer:
        """The fused step's constants, in F.C_* and F.K_* order."""
        d, flt, g, nn, cfg = self.d, self.filter, self.gains, self._nn_args, self.cfg
        scal = np.zeros(F.N_SCALARS)
        for i, v in ((F.K_QG, flt._qg_scalar), (F.K_ADAPTIVE, flt.cfg.adaptive),
                     (F.K_AMIN, flt.cfg.alpha_min), (F.K_AMAX, flt.cfg.alpha_max),
                     (F.K_U0, self.u0), (F.K_RATE, g.cfg.rate_k1),
                     (F.K_DEADZONE, g.cfg.dead_zone), (F.K_DT, self.dt),
                     (F.K_NADAPT, g.n_adapt), (F.K_INV2B2, nn._inv2b2), (F.K_TAU, nn.cfg.tau),
                     (F.K_WMAX, nn.cfg.w_max), (F.K_THRESHOLD, nn.cfg.threshold),
                     (F.K_GMAX, cfg.compensation.gamma_max),
                     (F.K_DEADBAND, cfg.compensation.deadband),
                     (F.K_UMAX, self.p.pwm_input_max), (F.K_LIMIT, cfg.integral_limit),
                     (F.K_GATE, cfg.integral_gate), (F.K_INTEGRAL, self.features.integral),
                     (F.K_RBFNN, self.rbfnn is not None),
                     (F.K_COMP, self.features.compensation), (F.K_F0, self.F0),
                     (F.K_DETECT, cfg.detect_threshold), (F.K_CLEAR, cfg.clear_threshold),
                     (F.K_FDD, self.kind != "mrac")):
            scal[i] = float(v)
        arrays = [d.Ad, d.Bd, flt.B, flt.R, self._q0, self._fdd_params, g.P, g.BtP, g.lo, g.hi,
                  nn.centers, nn._cc, nn.in_idx, nn.in_scale, nn.out_idx, d.Amd, d.Bmd_mod,
                  self._r_step, scal]
        buf = F.Buffer([np.shape(a) for a in arrays])
        for i, a in enumerate(arrays):
            buf.view(i)[...] = a
        return buf

    # -- its parts ---------------------------------------------------------------------------
    def _law(self, xa: np.ndarray, r: np.ndarray, gamma_hat: np.ndarray):
        """The control law at the estimate ``xa`` and the shaped reference ``r``: MRAC with
        integral action on the heading-frame tracking error (eq. 30-34, 41-44), the RBFNN's
        reference-model term (eq. 37-40, 43), the compensation (eq. 51), the input limits, and
        one period of the reference model (eq. 32 / 37) and of the integral (eq. 30).
        Returns (u, |e|). kernels.control_law is the same computation, compiled."""
        r = self._shape(r)
        c, s = math.cos(xa[IPSI]), math.sin(xa[IPSI])
        x = self._tracking_error(xa, r, c, s)                        # heading frame
        # the reference model starts where the vehicle is
        xm = to_heading(self.xm, c, s, self.pairs) if self.steps else x.copy()
        e = xm - x                                                   # model tracking error
        self.gains.update(e, x, self.dt)                             # eq. 41
        u = self.gains.control(x, self.u0)                           # eq. 34
        term = np.zeros(self.n)
        if self.rbfnn is not None:                                   # eq. 37-40, 43
            term = self.rbfnn.modification(x)
            if self.gains.active:                                    # same dead zone as eq. 41
                self.rbfnn.update(e, self.d.P, self.dt)
        u = self._limited(u, gamma_hat)                              # eq. 51, limits
        # eq. 37 (32 without the RBFNN) in error coordinates: r is constant over the period
        xm_next = self.d.Amd @ xm + self.d.Bmd_mod @ term
        if self.features.integral:                                   # eq. 30: e1' = r - y
            self._integrate(xm, xm_next, xa, r)
        self.xm = rotate(xm_next, c, s, self.pairs)
        return u, float(np.sqrt(e @ e))

    def _estimate(self, y: np.ndarray, applied) -> None:
        """The ATSKF over the periods since the last state: a prediction for each period whose
        state was lost, then a full step with this state (eq. 12-29), each with the input the
        vehicle applied in that period, A_k at the current heading, Q^x_k raised where the
        input model is known to be wrong and eq. 1's remainder as a known forcing
        (:meth:`_model_terms`)."""
        if self.u_prev is None:
            return                                       # the first state initialised the filter
        periods = list(applied) if applied is not None and len(applied) else [self.u_prev]
        xa = self._xa                                    # the last estimate
        c, s = math.cos(xa[IPSI]), math.sin(xa[IPSI])
        flt = self.filter
        # the full step with this state as one compiled call (estimate_step: the same A_k,
        # Q^x_k and f_k, E_k and cycle as the path's separate calls below)
        compiled = self.path is KERNEL and flt.compiled_ok()
        last = len(periods) - 1
        A = None
        if last or not compiled:                         # heading.scheduled
            A = np.empty_like(self.d.Ad)
            heading_model_into(self.d.Ad, c, s, A)
        guess = self.u_prev
        for j, u in enumerate(periods):
            known = u is not None
            u = np.asarray(u, dtype=float) if known else guess   # unknown: the vehicle holds
            guess = u                                           # the last command it had
            if j:
                xa = flt.x
            if j == last and compiled:
                estimate_step(self.d.Ad, c, s, xa, u, self.u0, known, self.unmodelled,
                              self._q0, self._fdd_params, self.d.Bd, flt.B, flt.R,
                              flt._qg_scalar, flt.cfg.adaptive, flt.cfg.alpha_min,
                              flt.cfg.alpha_max, flt.x_bar, flt.gamma, flt.Px, flt.Pg, flt.V, y,
                              flt.r, flt.S, flt.K_x, flt.K_gamma)
                return
            Q, f = self.path.model(self, xa, u, known, c, s)
            E = fault_input_matrix(self.d.Bd, u)                    # eq. 10
            if j < last:
                flt.predict(u - self.u0, E, A, Q, f)
            else:
                self.path.atskf(flt, u - self.u0, y, E, A, Q, f)

    def _pack_fdd_params(self) -> np.ndarray:
        """The nominal parameters of :meth:`_model_terms` in kernels.model_terms' layout."""
        p, fc = self.p, self.cfg.fdd
        k1, k2, k3 = p.drag_translational_nspm
        k4, k5, k6 = p.drag_rotational
        m, L = p.mass_kg, p.arm_length_m
        return np.array([
            m, p.gravity_mps2, L, p.yaw_moment_coeff_m, p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2,
            k1 / m, k2 / m, k3 / m, L * k4 / p.ixx_kgm2, L * k5 / p.iyy_kgm2, k6 / p.izz_kgm2,
            p.motor_bandwidth_radps, p.thrust_gain_n * p.motor_bandwidth_radps,
            p.thrust_rate_min_nps, p.thrust_rate_max_nps, self.F0, self.dt, fc.uncertainty,
            fc.rate_margin, float(fc.unmodelled_hold_steps), fc.q_thrust_unmodelled,
            fc.q_thrust_missing])

    def _model_terms(self, xa: np.ndarray, u: np.ndarray, known: bool, c: float, s: float):
        """Q^x_k and the known forcing f_k for one period with input ``u`` at the estimate
        ``xa`` (deviation thrusts, world frame; c, s of its heading).

        Q^x_k (FDDConfig): the base diagonal; plus (uncertainty * |term| * dt)^2 on the rates
        driven by the entries delta A scales; a rate-limited motor's thrust raised to
        q_thrust_unmodelled for the hold time; every thrust to q_thrust_missing when the input
        is not known.

        f_k: what eq. 1 (nominal parameters) adds over one period to the linear model at the
        estimate: the thrust's tilt loss (U1 cos phi cos theta), the tilt-times-excess-thrust
        terms of the horizontal accelerations, drag; held over the period (dt^2/2 on the
        positions, dt on the velocities). Without it a 3 m/s manoeuvre's tilt read as LOE on
        all four motors at once."""
        p, fc = self.p, self.cfg.fdd
        dt, k = self.dt, fc.uncertainty
        F = [float(v) + self.F0 for v in xa[IF]]
        gam = self.filter.gamma
        w, Kw = p.motor_bandwidth_radps, p.thrust_gain_n * p.motor_bandwidth_radps
        lo, hi = p.thrust_rate_min_nps, p.thrust_rate_max_nps
        q = self._q0.copy()
        for i in range(4):                          # eq. 6 before its limits
            drive = Kw * (1.0 - min(max(float(gam[i]), 0.0), 1.0)) * float(u[i]) - w * F[i]
            if drive > fc.rate_margin * hi or drive < fc.rate_margin * lo:
                self.unmodelled[i] = fc.unmodelled_hold_steps + 1
            elif self.unmodelled[i] > 0:
                self.unmodelled[i] -= 1
            qi = q[12 + i] + (k * abs(min(max(drive, lo), hi)) * dt) ** 2
            if self.unmodelled[i] > 0:
                qi = max(qi, fc.q_thrust_unmodelled)
            if not known:
                qi = max(qi, fc.q_thrust_missing)
            q[12 + i] = qi
        phi, th = float(xa[IPHI]), float(xa[ITH])
        L, ky, g = p.arm_length_m, p.yaw_moment_coeff_m, p.gravity_mps2
        q[IPHID] += (k * L * (F[2] - F[3]) / p.ixx_kgm2 * dt) ** 2
        q[ITHD] += (k * L * (F[0] - F[1]) / p.iyy_kgm2 * dt) ** 2
        q[IPSID] += (k * ky * (F[0] + F[1] - F[2] - F[3]) / p.izz_kgm2 * dt) ** 2
        tilt = (k * g * max(abs(th), abs(phi)) * dt) ** 2
        q[IXD] += tilt
        q[IYD] += tilt
        # eq. 1 minus its linearisation (eq. 3-4 at the heading), at the estimate
        x_abs = xa.copy()
        x_abs[IF] += self.F0
        a_nl = rigid_body_accel(x_abs, p)
        ax_h, ay_h = g * th, -g * phi                  # eq. 3 in the heading frame
        dU = (F[0] + F[1] + F[2] + F[3] - 4.0 * self.F0) / p.mass_kg
        a_lin = (c * ax_h - s * ay_h, s * ax_h + c * ay_h, dU,
                 L * (F[2] - F[3]) / p.ixx_kgm2, L * (F[0] - F[1]) / p.iyy_kgm2,
                 ky * (F[0] + F[1] - F[2] - F[3]) / p.izz_kgm2)
        f = np.zeros(NA)
        for row, pos, an, al in zip(_ACC, _POS, a_nl, a_lin):
            f[row] = dt * (an - al)
            f[pos] = 0.5 * dt * dt * (an - al)
        return np.diag(q), f

    def _tracking_error(self, xa: np.ndarray, r: np.ndarray, c: float, s: float) -> np.ndarray:
        """x-tilde = T(psi)^T (x - S r): the tracking state (x_a, and e1 with integral action)
        relative to the reference, horizontal pairs in the heading frame, yaw error wrapped."""
        x = np.concatenate([xa, self.e1]) if self.features.integral else xa.copy()
        x[self._out] -= r
        x[IPSI] = wrap_angle(x[IPSI])
        return to_heading(x, c, s, self.pairs)

    def _integrate(self, xm: np.ndarray, xm_next: np.ndarray, xa: np.ndarray,
                   r: np.ndarray) -> None:
        """Eq. 30's e1' = r - y, with anti-wind-up (conditional integration): an axis integrates
        only while its shaped reference is at the set-point and the reference model's output is
        within ``integral_gate`` of it (not while the reference ramps or the reference model is
        still on its way: that lag is the designed response, not a model error), and |e1| is
        clamped. The reference model's own integral states (eq. 32) get the same gate and clamp,
        so the model error e carries no wind-up. Without the gate a 6 m move wound e1 up to its
        clamp and the vehicle settled 0.65 m off the set-point (issue 7)."""
        lim, gate, dt = self.cfg.integral_limit, self.cfg.integral_gate, self.dt
        for i, idx in enumerate(self._out):
            err = float(r[i] - xa[idx])
            if i == 3:
                err = wrap_angle(err)
            # xm is in error coordinates: its output entries are y_m - r
            if self._ramping[i] or abs(xm[idx]) > gate or abs(err) > gate:
                xm_next[NA + i] = xm[NA + i]                     # hold both integrals
            else:
                self.e1[i] = min(max(self.e1[i] + dt * err, -lim), lim)
                xm_next[NA + i] = min(max(xm_next[NA + i], -lim), lim)

    def _unwrap_heading(self, y: np.ndarray) -> np.ndarray:
        """A measured yaw in (-pi, pi] made continuous with the estimate (the models need psi
        to be continuous through +/-pi)."""
        if self.u_prev is None:
            return y
        y = y.copy()
        ref = self._xa[IPSI]                             # the last estimate
        y[IPSI] = ref + wrap_angle(y[IPSI] - ref)
        return y

    def _shape(self, r: np.ndarray) -> np.ndarray:
        """Reference shaping: the commanded reference moves towards ``r`` at no more than
        ``reference_rate_limit`` (as PX4's and ArduPilot's position controllers shape a step
        set-point), so a square wave does not turn into a bang-bang input. Yaw turns the short
        way. Same for every controller. The reference model, kept relative to the shaped
        reference, moves back by the same amount."""
        rs, xm = self.r_shaped, self.xm
        want, d = self._shaping_step(r, rs)
        for i, idx in enumerate(self._out):
            self._ramping[i] = abs(want[i] - d[i]) > 1e-12     # still on the way after this period
            rs[i] += d[i]
            xm[idx] -= d[i]
        return rs.copy()

    def _shaping_step(self, r: np.ndarray, rs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far the shaped reference ``rs`` would go towards ``r`` (yaw the short way) and
        how far it goes this period, at most the rate limit: (want, d)."""
        want = np.asarray(r, dtype=float) - rs
        want[3] = wrap_angle(float(want[3]))
        return want, np.minimum(np.maximum(want, -self._r_step), self._r_step)

    def _limited(self, u: np.ndarray, gamma_hat: np.ndarray) -> np.ndarray:
        """Eq. 51 (where the controller compensates), then the input limits."""
        if self.features.compensation:
            u = compensate(u, gamma_hat, self.cfg.compensation)
        return np.minimum(np.maximum(u, 0.0), self.p.pwm_input_max)

    def _detections(self, g: np.ndarray) -> tuple[str, ...]:
        """A detection when gamma-hat crosses ``detect_threshold``; a new detection when a
        detected fault's estimate moves by more than ``detect_threshold`` from the value last
        announced (a fault that grows, 0.20 -> 0.36, is announced again); cleared below
        ``clear_threshold``."""
        events = []
        th = self.cfg.detect_threshold
        g = g.tolist()                       # Python floats: the same values, faster to compare
        for i in range(4):
            if self.detected[i] and g[i] < self.cfg.clear_threshold:
                self.detected[i] = False
                events.append(_fdd_text(i, None))
            elif g[i] > th and (not self.detected[i] or abs(g[i] - self.announced[i]) > th):
                self.detected[i] = True
                self.announced[i] = g[i]
                events.append(_fdd_text(i, g[i]))
        return tuple(events)

    # -- compatibility switches -------------------------------------------------------------
    @property
    def use_kernel(self) -> bool:
        return self.path.name == "kernel"

    @use_kernel.setter
    def use_kernel(self, on: bool) -> None:
        self.path = KERNEL if on else NUMPY

    def time_steps(self) -> dict[str, list[float]]:
        """Time the numeric steps from now on; returns the dict the timings go to."""
        timing: dict[str, list[float]] = {}
        self.path = TimedPath(self.path, timing)
        return timing
