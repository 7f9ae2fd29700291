"""The tracking controllers, built from the nominal model only (docs/architecture.md).

``afttcs`` (the paper's proposed system): ATSKF state and fault estimates (eq. 12-29) -> MRAC
with integral action (eq. 30-34, 41-44) -> reference model modified by the RBFNN (eq. 37-40,
43) -> fault compensation u = u_nom / (1 - gamma-hat) (eq. 50-51). ``mrac`` (the paper's "normal
controller") is afttcs without integral action, RBFNN and compensation (design.py).

Both work in deviations from the nominal hover trim u0 = m g / (4 K) and on the heading-frame
tracking error x-tilde = T(psi)^T (x - S r) (heading.py): u = u0 + K-hat_1 x-tilde (eq. 34 with
K-hat_2 = -K-hat_1 S), clipped to [0, u_max].

A :class:`TrackingController` is its state buffer and constants (state.py) and four parts, each
a view of its own slots: the :class:`Estimator` (the ATSKF), the :class:`TrackingLaw`, the
:class:`FaultMonitor` and the :class:`Predictor`. Each control period is one call of the compiled
period.period; the numpy form of the same equations is tests/reference/.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from time import perf_counter

import numpy as np

from ..events import Detection
from ..model.kinematics import euler_rates_to_body
from ..model.rigid_body import pack_body
from ..params import RotorParams, VehicleParams
from ..statevec import NA, NP, NY
from .config import ControllerConfig, load_controller_config
from .loss_detector import LossDetector
from .design import CONTROLLER_FEATURES, CONTROLLER_KINDS, Design, Features, design
from .mrac import gain_bounds
from .atskf_kernel import N_GAMMA
from .period import period, plan
from .rbfnn import rbf_grid, regressor_table
from .relaxed_hover import RelaxedHover, motor_period, yaw_balance_limit
from .state import (ACTIVE, APPLIED, CONSTANTS, HOLD_GAMMA, K, N_CLIPPED, N_PERIODS, QUIET,
                    RESTART, STATE, output_layout)

__all__ = ["TrackingController", "StepInfo", "ControllerConfig", "load_controller_config",
           "CONTROLLER_KINDS", "CONTROLLER_FEATURES", "Design", "Features", "design"]


@dataclass
class StepInfo:
    """What one control step produced (for logs, telemetry and MAVLink)."""

    u: np.ndarray                  # commanded PWM inputs, total (trim included), [0, u_max]
    gamma_hat: np.ndarray | None   # the FDD's LOE per motor, relative to the common thrust
                                   # deficit (period.monitor; None for mrac, which has no FDD)
    x_hat: np.ndarray              # estimated x_a (absolute thrusts, world frame)
    model_error: float             # |e|
    rbfnn_applied: bool
    events: tuple[Detection, ...]  # the fault monitor's detections and clearings
    thrust_margin: float | None = None   # hover thrust over the maximum, as the FDD estimates it
    delta_hat: np.ndarray | None = None  # the RBFNN's model error on its output rows (None: no RBFNN)


def _weights(d: Design, cfg: ControllerConfig) -> np.ndarray:
    """The RBFNN's weight table (rbfnn.regressor_table; none without the RBFNN)."""
    if not d.features.rbfnn:
        return np.zeros((0, 3))
    return regressor_table(cfg.rbfnn, d.A0)


def _state_buffer(d: Design, cfg: ControllerConfig, y0: np.ndarray):
    """The controller's state (state.STATE) at its start: the filter's initial estimate from
    the first measurement, its initial covariances (the bias vector: the four faults, then the
    RBFNN's weights), the designed gains."""
    n = d.Am.shape[0]
    nw = len(_weights(d, cfg))
    p = N_GAMMA + nw
    buf = STATE.layout({
        "x_bar": NA, "gamma": p, "Px": (NA, NA), "Pg": (p, p), "V": (NA, p), "res": NP,
        "res_cov": (NP, NP), "K_x": (NA, NP), "K_gamma": (p, NP), "xa": NA, "unmodelled": 4,
        "xm": n, "e1": NY, "r_shaped": NY, "ramping": NY, "K1": d.K1.shape,
        "dhat": len(cfg.rbfnn.output_index), "f_model": 4, "detected": 4, "announced": 4,
        "common": 2, "u_prev": 4, "count": QUIET + 1}).new()
    buf.view("x_bar")[:NP] = y0
    buf.view("Px")[...] = cfg.atskf.p0_state * np.eye(NA)
    buf.view("Pg")[...] = np.diag([cfg.atskf.p0_gamma] * N_GAMMA + [cfg.rbfnn.p0_weight] * nw)
    buf.view("xa")[...] = buf.view("x_bar") + buf.view("V") @ buf.view("gamma")   # eq. 28
    buf.view("K1")[...] = d.K1
    return buf


def _constants(p: VehicleParams, cfg: ControllerConfig, d: Design, kind: str):
    """The controller's constants (state.CONSTANTS), scalars (state.K) and the FDD's nominal
    parameters (state.M)."""
    fc, ac, nc, cc = cfg.fdd, cfg.atskf, cfg.rbfnn, cfg.compensation
    lo, hi = gain_bounds(d.K1, cfg.adaptation)
    centers = rbf_grid(nc)
    fdd = pack_body(p) + [
        p.motor_bandwidth_radps, p.thrust_gain_n * p.motor_bandwidth_radps, p.thrust_rate_min_nps,
        p.thrust_rate_max_nps, p.hover_thrust_n, p.dt_s, fc.uncertainty, fc.rate_margin,
        float(fc.unmodelled_hold_steps), fc.q_thrust_unmodelled, fc.q_thrust_missing]
    scal = {
        "q_gamma": ac.q_gamma, "adaptive": ac.adaptive, "alpha_min": ac.alpha_min,
        "alpha_max": ac.alpha_max, "u0": p.hover_input, "rate": cfg.adaptation.rate_k1,
        "dead_zone": cfg.adaptation.dead_zone, "dt": p.dt_s, "n_adapt": NA,
        "inv2b2": 1.0 / (2.0 * nc.width ** 2), "w_max": nc.w_max,
        "threshold": nc.threshold, "gamma_max": cc.gamma_max, "deadband": cc.deadband,
        "u_max": p.pwm_input_max, "limit": cfg.integral_limit, "settle": cfg.integral_model_settled,
        "hold": cfg.integral_hold_s,
        "integral": d.features.integral, "rbfnn": d.features.rbfnn,
        "modify": d.features.rbfnn and nc.modify_reference,
        "compensation": d.features.compensation, "F0": p.hover_thrust_n,
        "detect": cfg.detect_threshold, "clear": cfg.clear_threshold, "fdd": kind != "mrac",
        "ground": fc.ground_height_m, "spin_max": fc.spin_max_radps}
    values = {
        "Ad": d.Ad, "Bd": d.Bd, "R": np.diag(ac.r_meas), "q0": np.array(ac.q_state),
        "fdd": np.array(fdd), "P": d.P, "BtP": d.B.T @ d.P, "lo": lo, "hi": hi,
        "centers": centers, "cc": (centers ** 2).sum(axis=1),
        "in_idx": np.array(nc.input_index, dtype=float),
        "in_scale": np.array(nc.input_scale), "out_idx": np.array(nc.output_index, dtype=float),
        "Amd": d.Amd, "Bmd": d.Bmd_mod, "r_step": np.array(cfg.reference_rate_limit) * p.dt_s,
        "reg": _weights(d, cfg),
        "scal": np.array([float(scal[name]) for name in K._fields])}
    buf = CONSTANTS.layout({name: np.shape(values[name]) for name in CONSTANTS.names}).new()
    for name in CONSTANTS.names:
        buf.view(name)[...] = values[name]
    return buf


class _Views:
    """Named views of some of a controller's state slots."""

    SLOTS: tuple[str, ...] = ()

    def __init__(self, state):
        for name in self.SLOTS:
            setattr(self, name, state.view(name))


class Estimator(_Views):
    """The ATSKF (eq. 12-29): the fault-free state filter (x_bar, Px), the fault filter (gamma,
    Pg), their coupling V, and after each cycle the residual ``res``, its covariance
    ``res_cov`` and the gains ``K_x``, ``K_gamma`` (as filterpy keeps them); ``x`` is eq. 28's
    compensated estimate after the last period."""

    SLOTS = ("x_bar", "gamma", "Px", "Pg", "V", "res", "res_cov", "K_x", "K_gamma", "unmodelled")

    def __init__(self, state):
        super().__init__(state)
        self.x = state.view("xa")
        self.bias = self.gamma                 # the bias vector: gamma, then the RBFNN's weights
        self.gamma = self.bias[:N_GAMMA]


class TrackingLaw(_Views):
    """The tracking law's state (eq. 30-44, 37-40): the adapted gains K1 (eq. 41), the RBFNN's
    Delta-hat (``dhat``) and weights ``W`` (the ATSKF's bias entries after gamma: rbfnn.py), the
    reference model xm (eq. 32/37), the integral e1 (eq. 30), the shaped reference and which of
    its axes still ramp."""

    SLOTS = ("K1", "dhat", "xm", "e1", "r_shaped", "ramping")

    def __init__(self, state):
        super().__init__(state)
        self._count = state.view("count")
        self.W = state.view("gamma")[N_GAMMA:]

    @property
    def bound_hits(self) -> int:
        """Periods in which eq. 41's projection clipped a gain."""
        return int(self._count[N_CLIPPED])

    @property
    def active(self) -> bool:
        """The last period adapted (outside eq. 41's dead zone)."""
        return bool(self._count[ACTIVE])

    @property
    def rbfnn_applied(self) -> bool:
        """The last period's RBFNN term was added to the reference model (Remark 3)."""
        return bool(self._count[APPLIED])


class FaultMonitor(_Views):
    """Which motors are diagnosed faulty (``detected``), the relative loss last announced for
    each, the thrust deficit common to every motor and its announcement (``common``;
    period.monitor);
    :meth:`events` reads a period's detections and clearings from its output: a motor's with
    its loss relative to the others, the common deficit's (motor 0, kind "thrust") with the
    hover thrust it leaves as a fraction of the maximum."""

    SLOTS = ("detected", "announced", "common")

    def events(self, out) -> tuple[Detection, ...]:
        n = out.view("n_events")[0]
        if not n:
            return ()
        ev, g = out.view("events").tolist(), out.view("gamma_hat").tolist()
        found = [Detection(i + 1, "clear") if ev[i] < 0 else Detection(i + 1, "detect", g[i])
                 for i in range(4) if ev[i]]
        if ev[4]:
            found.append(Detection(0, "thrust", float(out.view("thrust_margin")[0])))
        return tuple(found)


class Predictor:
    """The inputs the law would command over the next periods if no state came (a lossy
    link's plan; period.plan)."""

    def __init__(self, state, consts):
        self._args = state.args + consts.args

    def inputs(self, u: np.ndarray, r: np.ndarray, n: int) -> list[np.ndarray]:
        if n == 0:
            return []
        rows = np.empty((n, 4))
        plan(*self._args, np.asarray(u, dtype=float), np.asarray(r, dtype=float), n, rows)
        return list(rows)


HEALTHY_MIN_N = 1.0     # below this a healthy motor's thrust says nothing of its capacity
SETTLE_S = 1.0          # no hand-over in a controller's first second (its thrusts converge)
DESPUN_RADPS = 0.5      # the hand-back once the spin is below this


class YawFree:
    """The hand-over to the relaxed hover and back (relaxed_hover.py; docs/design-choices.md,
    "Losing a motor: yaw given up"), once a period after the compiled period.

    A motor's capacity (the thrust it gives at u_max) as the FDD sees it: (1 - gamma-hat) F-bar,
    or less, F-bar times the ATSKF's estimate of its thrust over the thrust a healthy motor
    would give with the inputs applied (eq. 5-6 from the same start: the estimate follows a loss
    within a few periods, where gamma-hat takes a second; at u_max it is the thrust estimate
    itself). The hand-over, aloft, once the controller has flown SETTLE_S: a
    motor's capacity below a quarter of the weight, m g / 4 (1 - ``margin``), for ``hold_s``
    (event "yaw_free", that motor, its LOE); or at once when the loss detector
    (loss_detector.py) reads a sudden loss beyond the envelope from the body rates (a motor that
    stops: three periods), the motor's capacity and thrust then its verdict's, the ATSKF's thrust
    estimate lagging the loss. The relaxed hover then flies with the capacities
    (their means over the hold) and learns the faulted motor's from the body rates
    (RelaxedHover.learn_capacity: the FDD's eq. 1 does not hold on a spinning vehicle). The
    hand-back: once every capacity is above m g / 4 (1 + ``release``) the relaxed hover brakes
    the spin, and when it is below DESPUN_RADPS for ``hold_s``, event "yaw_held": the
    tracking law restarts at the vehicle, and a new hand-over waits SETTLE_S again. The ATSKF's state filter and the
    fault monitor run throughout, on the inputs the vehicle applied; its fault filter holds its
    estimate while yaw-free (eq. 1, its model, does not hold there)."""

    def __init__(self, p: VehicleParams, cfg: ControllerConfig, rotor: RotorParams | None):
        c = cfg.relaxed_hover
        self.p = p
        quarter = (1.0 - yaw_balance_limit(p)) * p.thrust_max_n     # m g / 4
        self.low, self.high = quarter * (1.0 - c.margin), quarter * (1.0 + c.release)
        self.hold = max(1, int(round(c.hold_s / p.dt_s)))
        self.ground = cfg.fdd.ground_height_m
        self.controller = RelaxedHover(p, c, rotor)
        self.active = False
        self.held = 0                   # periods the hand-over's (or hand-back's) condition held
        self.motor = 0                  # the motor whose loss made the hand-over (1..4)
        self.cap = np.full(4, p.thrust_max_n)
        self.window = np.zeros(4)       # the capacities' sum over the condition's periods
        self.healthy: np.ndarray | None = None   # the thrusts healthy motors would give now
        self.periods = 0
        self.settle = int(round(SETTLE_S / p.dt_s))
        rate_sd = (math.sqrt(cfg.atskf.r_meas[7]), math.sqrt(cfg.atskf.r_meas[9]))
        self.detector = LossDetector(p, rotor, rate_sd, max(1, int(round(c.loss_window_s / p.dt_s))),
                                     c.loss_threshold, 1.0 - self.low / p.thrust_max_n)

    def capacities(self, gamma: np.ndarray, thrusts: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Each motor's capacity this period (class doc), unfiltered; ``u`` the inputs applied
        over the period that led to it, which move the healthy motors' model first."""
        p = self.p
        if self.healthy is None:
            self.healthy = np.asarray(thrusts, dtype=float).copy()
        self.healthy = motor_period(p, self.healthy, p.thrust_gain_n * np.asarray(u))
        cap = (1.0 - np.clip(gamma, 0.0, 1.0)) * p.thrust_max_n
        known = self.healthy > HEALTHY_MIN_N            # a ratio of thrusts, not of noise
        ratio = np.maximum(thrusts, 0.0) / np.maximum(self.healthy, HEALTHY_MIN_N)
        return np.where(known, np.minimum(cap, ratio * p.thrust_max_n), cap)

    def step(self, y: np.ndarray, r: np.ndarray, gamma: np.ndarray, thrusts: np.ndarray,
             u_prev: np.ndarray, known: bool = True
             ) -> tuple[np.ndarray | None, tuple[Detection, ...]]:
        """This period's relaxed-hover inputs (None: the tracking law's stand) and events;
        ``u_prev`` the inputs the vehicle applied over the period that led to this state
        (``known``: exactly one period, its input known)."""
        now = self.capacities(gamma, thrusts, u_prev)
        self.periods += 1
        events: tuple[Detection, ...] = ()
        if not self.active:
            aloft = y[4] > self.ground
            om = euler_rates_to_body(y[6], y[8], y[7], y[9], y[11])
            sudden = self.detector.update(om, u_prev if known and aloft else None, gamma, thrusts)
            worst = int(np.argmin(now))
            settled = self.periods > self.settle      # the filter's thrusts have converged
            start = np.asarray(thrusts, dtype=float)
            if sudden is not None and settled:        # a sudden loss: hand over at once
                worst, loss, thrust = sudden
                start = start.copy()
                start[worst] = thrust                 # the ATSKF's estimate lags the loss
                self.cap = now.copy()
                self.cap[worst] = (1.0 - loss) * self.p.thrust_max_n
            else:
                over = now[worst] < self.low and aloft and settled
                self.held = self.held + 1 if over else 0
                self.window = self.window + now if over else np.zeros(4)
                if self.held < self.hold:
                    return None, ()
                self.cap = self.window / self.hold
            self.active, self.held, self.motor = True, 0, worst + 1
            self.window = np.zeros(4)
            self.detector.reset()
            self.controller.start(start, self.cap, worst)
            loss = 1.0 - self.cap[worst] / self.p.thrust_max_n
            events = (Detection(self.motor, "yaw_free", float(loss)),)
        else:
            self.cap = self.controller.cap
            recovered = self.cap.min() > self.high
            # the fault has cleared: brake the spin first, hand back once it has stopped
            self.controller.despin = recovered
            still = abs(self.controller.spin) < DESPUN_RADPS
            self.held = self.held + 1 if recovered and still else 0
            if self.held >= self.hold:
                self.active, self.held = False, 0
                self.periods, self.healthy = 0, None      # settle again before a hand-over
                loss = 1.0 - self.cap[self.motor - 1] / self.p.thrust_max_n
                return None, (Detection(self.motor, "yaw_held", float(loss)),)
        return self.controller.step(y, r, bool(y[4] <= self.ground)), events


class TrackingController:
    """One controller instance; call :meth:`step` once per control period. ``yaw_free``: it may
    hand over to the relaxed hover after a motor loss (:class:`YawFree`; controllers with an
    FDD, on a vehicle whose rotational dynamics are a rigid body's: ``rotor`` its rotors)."""

    def __init__(self, p: VehicleParams, cfg: ControllerConfig, kind: str, y0: np.ndarray,
                 d: Design | None = None, yaw_free: bool = False,
                 rotor: RotorParams | None = None):
        self.p, self.cfg, self.kind = p, cfg, kind
        self.d = d if d is not None else design(p, cfg, kind)
        self.features = self.d.features
        self.state = _state_buffer(self.d, cfg, np.asarray(y0, dtype=float))
        self.consts = _constants(p, cfg, self.d, kind)
        self.out = output_layout(len(cfg.rbfnn.output_index)).new()
        self.estimator = Estimator(self.state)
        self.law = TrackingLaw(self.state)
        self.monitor = FaultMonitor(self.state)
        self.predictor = Predictor(self.state, self.consts)
        self.u_prev = self.state.view("u_prev")
        self._count = self.state.view("count")
        self._timing: list[float] | None = None
        self._one, self._known_one = np.zeros((1, 4)), np.ones(1)   # the common period's input
        self.yaw_free = YawFree(p, cfg, rotor) \
            if yaw_free and cfg.relaxed_hover.enabled and kind != "mrac" else None

    @property
    def yaw_given_up(self) -> bool:
        """The relaxed hover flies (YawFree)."""
        return self.yaw_free is not None and self.yaw_free.active

    @property
    def steps(self) -> int:
        return int(self._count[N_PERIODS])

    @property
    def detected(self) -> np.ndarray:
        return self.monitor.detected

    def step(self, y: np.ndarray, r: np.ndarray, applied=None) -> StepInfo:
        """One control period.

        ``y``: the measured x_p (eq. 4) at this step, world frame. ``r``: the set-point
        [x, y, z, psi]. ``applied``: the PWM inputs the vehicle applied in each period since the
        previous state, oldest first (more than one when states were lost; an entry None where
        that period's input is not known); None means the controller's own last command, once.
        Wrong sizes are a ValueError: the compiled code reads them unchecked."""
        y = np.asarray(y, dtype=float)
        r = np.asarray(r, dtype=float)
        inputs, known = self._inputs(applied)
        if y.shape != (NP,) or r.shape != (NY,):
            raise ValueError(f"step: y and r must have {NP} and {NY} entries, got {y.shape} and "
                             f"{r.shape}")
        t0 = perf_counter() if self._timing is not None else 0.0
        period(*self.state.args, *self.consts.args, y, r, inputs, len(known), known,
               *self.out.args)
        if self._timing is not None:
            self._timing.append(perf_counter() - t0)
        events = self.monitor.events(self.out)
        if self.yaw_free is None:
            return self._info(events)
        yf = self.yaw_free
        was = yf.active
        u, more = yf.step(y, r, self.estimator.gamma, self.out.view("x_abs")[12:16], inputs[-1],
                          len(known) == 1 and bool(known[0]))
        if u is not None:
            self.out.view("u")[:] = u
            self.u_prev[:] = u
            # the faulted motor's loss as the relaxed hover learns it (the fault filter holds
            # the estimate it had at the hand-over): what the telemetry and the record say
            m = yf.motor - 1
            self.out.view("gamma_hat")[m] = 1.0 - yf.cap[m] / self.p.thrust_max_n
        elif was:                             # handed back: the law restarts at the vehicle
            self._restart_law(y)
        # yaw-free, eq. 1 does not hold: the fault filter holds its estimate (the next periods)
        self._count[HOLD_GAMMA] = 1.0 if yf.active else 0.0
        return self._info(events + more)

    def _restart_law(self, y: np.ndarray) -> None:
        """The tracking law from the vehicle as it is (after the relaxed hover): the designed
        gains, no integral, the shaped reference at the measured outputs, the reference model
        at the vehicle (the next period, as at a controller's first)."""
        self.law.K1[...] = self.d.K1
        self.law.e1[...] = 0.0
        self.law.r_shaped[:] = (y[0], y[2], y[4], self.estimator.x[10])
        self._count[RESTART] = 1.0
        self._count[QUIET] = 0.0                # and the integral's hold starts again

    def _inputs(self, applied) -> tuple[np.ndarray, np.ndarray]:
        """The period kernel's ``inputs`` and ``known`` for :meth:`step`'s ``applied``."""
        if applied is None or len(applied) == 0:
            self._one[0] = self.u_prev                      # the controller's own last command
            return self._one, self._known_one
        if len(applied) == 1 and applied[0] is not None and np.shape(applied[0]) == (4,):
            self._one[0] = applied[0]                       # the common period: one input known
            return self._one, self._known_one
        inputs, known = np.zeros((len(applied), 4)), np.zeros(len(applied))
        for j, u in enumerate(applied):
            if u is None:
                continue
            u = np.asarray(u, dtype=float)
            if u.shape != (4,):
                raise ValueError(f"step: each applied input must have 4 entries, got {u.shape}")
            inputs[j], known[j] = u, 1.0
        return inputs, known

    def _info(self, events) -> StepInfo:
        o = self.out
        u = o.view("u").copy()
        x_abs = o.view("x_abs").copy()
        e_norm = float(o.view("e_norm")[0])
        if self.kind == "mrac":          # the normal controller has no FDD: no estimates out
            return StepInfo(u, None, x_abs, e_norm, False, ())
        return StepInfo(u, o.view("gamma_hat").copy(), x_abs, e_norm,
                        self.law.rbfnn_applied, events, float(o.view("thrust_margin")[0]),
                        o.view("dhat").copy() if self.features.rbfnn else None)

    def predicted_inputs(self, u: np.ndarray, r: np.ndarray, n: int) -> list[np.ndarray]:
        """The inputs for the ``n`` periods after this one's, if no state came (Predictor; the
        tracking law's plan). Flying yaw-free, this period's inputs held: the law's plan is
        not what flies."""
        if self.yaw_given_up:
            return [np.array(u, dtype=float) for _ in range(n)]
        return self.predictor.inputs(u, r, n)

    # -- the compiled flight loop (sim/loop.py) ---------------------------------------------
    def stretch_args(self) -> tuple | None:
        """The period kernel's buffers (state, its table, constants, theirs, output, its table)
        once the first period has initialised the controller, else None."""
        if not self.steps or self.yaw_free is not None:   # watched period by period (YawFree)
            return None
        return self.state.args + self.consts.args + self.out.args

    def after_stretch(self) -> tuple[Detection, ...]:
        """The last period's detections after a stretch of the compiled loop."""
        return () if self.kind == "mrac" else self.monitor.events(self.out)

    def time_steps(self) -> dict[str, list[float]]:
        """Time each period's compiled call from now on (the path that flies); returns the dict
        the timings go to."""
        self._timing = []
        return {"period": self._timing}

