"""The controller's equations in numpy: the reference the compiled period (src/qafttc_mav/
afttcs/period.py and kernels.py) is checked against, within rounding (tests/test_period.py).
It is the controller as it read before it was compiled, step by step: the ATSKF of
reference/atskf.py, eq. 41 and 34 (:class:`AdaptiveGains`), the RBFNN (:class:`RBFNN`), eq. 51
(:func:`compensate`), the shaping, the integral, the FDD's model terms and the detections."""

from __future__ import annotations

import math

import numpy as np

from qafttc_mav.afttcs.compensation import CompensationConfig
from qafttc_mav.afttcs.design import design
from qafttc_mav.afttcs.heading import PAIRS_X, rotate, scheduled, to_heading, wrap_angle
from qafttc_mav.afttcs.mrac import AdaptationConfig
from qafttc_mav.afttcs.atskf_kernel import GAMMA_HI, GAMMA_LO
from qafttc_mav.afttcs.period import THRUST_SETTLE_S
from qafttc_mav.afttcs.rbfnn import RBFNNConfig, rbf_grid, regressor_table
from qafttc_mav.events import Detection
from qafttc_mav.model.linear import fault_input_matrix
from qafttc_mav.statevec import (IF, IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ,
                                 IZD, NA, NP, NY, OUTPUT_INDEX)

from .atskf import ATSKF
from .dynamics import rigid_body_accel

_ACC = (IXD, IYD, IZD, IPHID, ITHD, IPSID)     # the rows eq. 1 gives accelerations for
_POS = (IX, IY, IZ, IPHI, ITH, IPSI)



def common_mode(g: np.ndarray, held: float, th: float) -> float:
    """The thrust deficit common to every motor: the mean of the two smallest estimates while
    all lie within ``th`` of each other, else ``held`` (period.common_mode)."""
    if g.max() - g.min() > th:
        return held
    return float(min(max(np.sort(g)[:2].mean(), GAMMA_LO), GAMMA_HI))


def relative_loss(g: np.ndarray, c: float) -> np.ndarray:
    """Each motor's loss relative to the common deficit ``c``, never below 0."""
    return g.copy() if c >= 1.0 else np.maximum(1.0 - (1.0 - g) / (1.0 - c), 0.0)


class AdaptiveGains:
    """K-hat_1 of eq. 34 with the law of eq. 41 (see the module doc for the sign), acting on the
    tracking-error state x-tilde = x - S r (S puts r = [x, y, z, psi] into the output entries).

    Eq. 42 is not integrated separately: K-hat_2 = -K-hat_1 S is tied to K-hat_1, so

        u = u0 + K-hat_1 x + K-hat_2 r = u0 + K-hat_1 (x - S r)          (eq. 34)

    and hovering at the reference stays the equilibrium whatever the adaptation does. With a free
    K-hat_2 (and absolute positions in the regressors of eq. 41-42) the adapted gains depended on
    where the vehicle flew, and the equilibrium moved off the reference as K-hat_1 and K-hat_2
    adapted apart: a 3 m set-point drifted back by 3 m (issue 7)."""

    def __init__(self, K1: np.ndarray, B: np.ndarray, P: np.ndarray, cfg: AdaptationConfig,
                 n_adapt: int | None = None):
        self.n_adapt = K1.shape[1] if n_adapt is None else n_adapt   # adapted columns of K1
        self.K1_nom = K1.copy()
        self.K1 = K1.copy()
        self.BtP = np.ascontiguousarray(B.T @ P)
        self.P = P
        self.cfg = cfg
        w = cfg.bound_rel * np.abs(K1) + cfg.bound_abs
        self.lo, self.hi = K1 - w, K1 + w
        self.active = False
        self.bound_hits = 0          # steps in which the projection clipped a gain

    @property
    def K2(self) -> np.ndarray:
        """The tied feedforward gain K-hat_2 = -K-hat_1 S."""
        return -self.K1[:, list(OUTPUT_INDEX)]

    def update(self, e: np.ndarray, x: np.ndarray, dt: float) -> None:
        """Integrate eq. 41 over one period (Euler), with dead zone and projection."""
        self.active = float(e @ self.P @ e) > self.cfg.dead_zone ** 2
        if not self.active:
            return
        K1 = self.K1.copy()
        n = self.n_adapt
        K1[:, :n] += dt * self.cfg.rate_k1 * np.outer(self.BtP @ e, x[:n])
        clipped = np.minimum(np.maximum(K1, self.lo), self.hi)
        if not np.array_equal(clipped, K1):
            self.bound_hits += 1
        self.K1 = clipped

    def control(self, x: np.ndarray, u0: float) -> np.ndarray:
        """Eq. 34 on the tracking-error state."""
        return u0 + self.K1 @ x



class RBFNN:
    """Eq. 38-40 with the weights as bias entries of the ATSKF (afttcs/rbfnn.py): the regressor
    columns of E_k, Delta-hat, the nominal motor model whose thrusts the regressors use, and
    eq. 37's term (Remark 3's threshold) from the last period's Delta-hat."""

    def __init__(self, cfg: RBFNNConfig, d, p):
        self.cfg = cfg
        self.d, self.dt, self.u0 = d, p.dt_s, p.hover_input
        self.tau = 1.0 / p.motor_bandwidth_radps
        self.centers = rbf_grid(cfg)
        self.in_idx = np.array(cfg.input_index, dtype=int)
        self.in_scale = np.array(cfg.input_scale)
        self.out_idx = np.array(cfg.output_index, dtype=int)
        self.table = regressor_table(cfg, d.A0).astype(int)
        self.n_weights = len(self.table)
        self.f_model = np.zeros(4)
        self.dhat = np.zeros(len(self.out_idx))
        self.applied = False

    def hidden(self, x: np.ndarray) -> np.ndarray:
        """Eq. 38."""
        s = x[self.in_idx] / self.in_scale
        return np.exp(-np.sum((self.centers - s) ** 2, axis=1) / (2.0 * self.cfg.width ** 2))

    def motor_rate(self, u: np.ndarray, gamma: np.ndarray) -> np.ndarray:
        """The nominal motors' thrust rate over the period (period.motor_rate)."""
        a, b = np.diag(self.d.Ad[IF, IF]), np.diag(self.d.Bd[IF])
        g = np.clip(gamma[:4], 0.0, 1.0)
        return (a * self.f_model + b * ((1.0 - g) * u - self.u0) - self.f_model) / self.dt

    def G(self, xa: np.ndarray, A: np.ndarray, f_rate: np.ndarray) -> np.ndarray:
        """Delta-hat = G W (kernels.rbfnn_terms)."""
        h = self.hidden(xa)
        xr = xa.copy()
        xr[IF] = self.f_model
        drift = ((A @ xr)[self.out_idx] - xr[self.out_idx]) / self.dt
        lag = (A[self.out_idx][:, IF] @ f_rate) * self.tau / self.dt
        G = np.zeros((len(self.out_idx), self.n_weights))
        for w, (j, b, t) in enumerate(self.table):
            G[b, w] = h[j] * (drift[b] if t == 0 else lag[b])
        return G

    def columns(self, G: np.ndarray) -> np.ndarray:
        """The weights' columns of E_k (kernels.rbfnn_columns)."""
        E = np.zeros((NA, self.n_weights))
        for b, ob in enumerate(self.out_idx):
            E[ob] += self.dt * G[b]
            if ob < 12 and ob % 2 == 1:
                E[ob - 1] += 0.5 * self.dt ** 2 * G[b]
        return E

    def modification(self, n_state: int) -> np.ndarray:
        """Eq. 37's term from the last Delta-hat, zero below Remark 3's threshold."""
        out = np.zeros(n_state)
        self.applied = bool(self.cfg.modify_reference
                            and np.abs(self.dhat).max() > self.cfg.threshold)
        if self.applied:
            out[self.out_idx] = self.dhat
        return out


def compensate(u_nominal: np.ndarray, gamma_hat: np.ndarray, common: float,
               cfg: CompensationConfig) -> np.ndarray:
    """Eq. 51 in exact form on the monitor's reading: u = u_nom / ((1 - c)(1 - l_i)), c the
    common deficit, l_i the relative loss, each 0 below the deadband, the total at most
    gamma_max (kernels.limited)."""
    c = min(max(common, 0.0), cfg.gamma_max)           # below the deadband or negative: 0
    c = c if c >= cfg.deadband else 0.0
    loss = relative_loss(gamma_hat, c)
    loss[loss < cfg.deadband] = 0.0
    g = np.minimum(1.0 - (1.0 - c) * (1.0 - loss), cfg.gamma_max)
    return u_nominal / (1.0 - g)


class ReferenceController:
    """The numpy controller: ``step(y, r, applied)`` as TrackingController.step, returning
    (u, gamma-hat, x-hat (absolute thrusts), |e|, rbfnn applied, detections)."""

    def __init__(self, p, cfg, kind, y0, d=None):
        self.p, self.cfg, self.kind = p, cfg, kind
        self.d = d if d is not None else design(p, cfg, kind)
        self.features = self.d.features
        self.dt, self.u0, self.F0 = p.dt_s, p.hover_input, p.hover_thrust_n
        self.gains = AdaptiveGains(self.d.K1, self.d.B, self.d.P, cfg.adaptation, n_adapt=NA)
        self.n = self.d.Am.shape[0]
        self.pairs = PAIRS_X if self.features.integral else PAIRS_X[:2]
        self.rbfnn = RBFNN(cfg.rbfnn, self.d, p) if self.features.rbfnn else None
        x0 = np.zeros(NA)
        x0[:NP] = y0
        nw = self.rbfnn.n_weights if self.rbfnn is not None else 0
        self.filter = ATSKF(self.d.Ad, self.d.Bd, self.d.Cy, cfg.atskf, x0=x0, n_extra=nw,
                            p0_extra=cfg.rbfnn.p0_weight)
        self._xa = self.filter.x
        self._q0 = np.array(cfg.atskf.q_state)
        self.e1 = np.zeros(NY)
        self.xm = np.zeros(self.n)
        self.u_prev = None
        self.r_shaped = None
        self._ramping = np.zeros(NY)
        self._quiet = 0                 # periods every axis's model has been settled
        self.detected = np.zeros(4)
        self.announced = np.zeros(4)
        self.thrust_low = 0
        self.common = 0.0
        self.unmodelled = np.zeros(4)
        self.steps = 0
        self._r_step = np.array(cfg.reference_rate_limit) * self.dt
        self._out = list(OUTPUT_INDEX)

    def step(self, y, r, applied=None):
        y, r = np.asarray(y, dtype=float), np.asarray(r, dtype=float)
        if self.r_shaped is None:
            self.r_shaped = r.copy()
        y = self._unwrap_heading(y)
        self._estimate(y, applied)                                   # eq. 12-29
        xa = self._xa = self.filter.x                                # eq. 28
        gamma_hat = self.filter.gamma[:4].copy()
        u, e_norm = self._law(xa, r, gamma_hat)                      # eq. 30-44, 37-40, 51
        self.u_prev = u
        if self.rbfnn is not None:       # the model error predicted over this period (eq. 40)
            A = scheduled(self.d.Ad, math.cos(xa[IPSI]), math.sin(xa[IPSI]))
            G = self.rbfnn.G(xa, A, self.rbfnn.motor_rate(u, self.filter.gamma))
            self.rbfnn.dhat = G @ self.filter.gamma[4:]
        self.steps += 1
        x_abs = xa.copy()
        x_abs[IF] += self.F0
        events = ()
        if self.kind != "mrac":
            self.common = common_mode(gamma_hat, self.common, self.cfg.detect_threshold)
            gamma_hat = relative_loss(gamma_hat, self.common)   # the FDD's per-motor estimate
            events = self._detections(gamma_hat, self.common)
        return u, gamma_hat, x_abs, e_norm, bool(self.rbfnn is not None and self.rbfnn.applied), events

    def _estimate(self, y, applied) -> None:
        """The ATSKF over the periods since the last state: a prediction for each lost one,
        then the full cycle with this state."""
        if self.u_prev is None:
            return                                       # the first state initialised the filter
        periods = list(applied) if applied is not None and len(applied) else [self.u_prev]
        c, s = math.cos(self._xa[IPSI]), math.sin(self._xa[IPSI])
        A = scheduled(self.d.Ad, c, s)
        guess = self.u_prev
        last = len(periods) - 1
        for j, u in enumerate(periods):
            known = u is not None
            u = np.asarray(u, dtype=float) if known else guess
            guess = u
            xa = self.filter.x          # A_k and the heading of the last estimate throughout
            Q, f = self._model_terms(xa, u, known, c, s)
            E = fault_input_matrix(self.d.Bd, u)                     # eq. 10
            if self.rbfnn is not None:                               # the weights' columns
                f_rate = self.rbfnn.motor_rate(u, self.filter.gamma)
                E = np.hstack([E, self.rbfnn.columns(self.rbfnn.G(xa, A, f_rate))])
            if j < last:
                self.filter.predict(u - self.u0, E, A, Q, f)
            else:
                self.filter.step(u - self.u0, y, E, A, Q, f,
                                 learn=y[IZ] > self.cfg.fdd.ground_height_m and u.min() > 0.0
                                 and abs(y[11]) <= self.cfg.fdd.spin_max_radps)
            if self.rbfnn is not None:
                self.rbfnn.f_model = self.rbfnn.f_model + self.dt * f_rate
                w = self.filter.gamma[4:]
                norm = np.linalg.norm(w)
                if norm > self.cfg.rbfnn.w_max:
                    self.filter.gamma = np.concatenate(
                        [self.filter.gamma[:4], w * self.cfg.rbfnn.w_max / norm])

    def predicted_inputs(self, u, r, n):
        xa = np.array(self.filter.x, dtype=float)
        gam_all = np.array(self.filter.gamma, dtype=float)
        gam = gam_all[:4]
        f_model = self.rbfnn.f_model.copy() if self.rbfnn is not None else None
        r = np.asarray(r, dtype=float)
        rs = np.array(self.r_shaped if self.r_shaped is not None else r, dtype=float)
        u = np.array(u, dtype=float)
        saved = self.unmodelled.copy()
        out = []
        for _ in range(n):
            c, s = math.cos(xa[IPSI]), math.sin(xa[IPSI])
            _, f = self._model_terms(xa, u, True, c, s)
            A = scheduled(self.d.Ad, c, s)
            nxt = A @ xa + self.d.Bd @ (u - self.u0) + fault_input_matrix(self.d.Bd, u) @ gam + f
            if self.rbfnn is not None:
                f_rate = self.rbfnn.motor_rate(u, gam_all)
                nxt = nxt + self.rbfnn.columns(self.rbfnn.G(xa, A, f_rate)) @ gam_all[4:]
                self.rbfnn.f_model = self.rbfnn.f_model + self.dt * f_rate
            xa = nxt
            rs = rs + self._shaping_step(r, rs)[1]
            x = self._tracking_error(xa, rs, math.cos(xa[IPSI]), math.sin(xa[IPSI]))
            u = self._limited(self.gains.control(x, self.u0), gam)
            out.append(u)
        self.unmodelled = saved
        if self.rbfnn is not None:
            self.rbfnn.f_model = f_model
        return out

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
        ea = e.copy()
        ea[IF] = e[IF] - e[IF].mean()        # the thrusts' common equilibrium is the vehicle's
        self.gains.update(ea, x, self.dt)                            # eq. 41
        u = self.gains.control(x, self.u0)                           # eq. 34
        term = np.zeros(self.n)
        if self.rbfnn is not None:                                   # eq. 37
            term = self.rbfnn.modification(self.n)
        u = self._limited(u, gamma_hat)                              # eq. 51, limits
        # eq. 37 (32 without the RBFNN) in error coordinates: r is constant over the period
        xm_next = self.d.Amd @ xm + self.d.Bmd_mod @ term            # integral states stay 0
        if self.features.integral:                                   # eq. 30: e1' = y_m - y
            self._integrate(e, xm, u, c, s)
        self.xm = rotate(xm_next, c, s, self.pairs)
        return u, float(np.sqrt(e @ e))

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

    def _integrate(self, e: np.ndarray, xm: np.ndarray, u: np.ndarray, c: float,
                   s: float) -> None:
        """Eq. 30 on the output the reference model does not explain: e1' = y_m - y in the
        world frame (``e`` = x_m - x in the heading frame), r - y once the model has settled.
        Anti-wind-up: nothing integrates in a period with a motor at its limit, nor until every
        axis's shaped reference has stopped and its reference model (``xm``, heading frame) has
        been within ``integral_model_settled`` of it for ``integral_hold_s``; |e1| is clamped."""
        lim, band = self.cfg.integral_limit, self.cfg.integral_model_settled
        xm_w = rotate(xm, c, s, self.pairs)             # the model relative to the shaped r
        if any(self._ramping[i] or abs(xm_w[idx]) > band for i, idx in enumerate(self._out)):
            self._quiet = 0
            return
        self._quiet += 1
        if (np.any(u <= 0.0) or np.any(u >= self.p.pwm_input_max)
                or self._quiet * self.dt < self.cfg.integral_hold_s - 1e-9):
            return
        ew = rotate(e, c, s, self.pairs)
        err = [ew[IX], ew[IY], ew[IZ], wrap_angle(ew[IPSI])]
        for i in range(4):
            self.e1[i] = min(max(self.e1[i] + self.dt * err[i], -lim), lim)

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
            common = common_mode(gamma_hat, self.common, self.cfg.detect_threshold)
            u = compensate(u, gamma_hat, common, self.cfg.compensation)
        return np.minimum(np.maximum(u, 0.0), self.p.pwm_input_max)

    def _detections(self, loss: np.ndarray, c: float) -> tuple:
        """gamma-hat as a common thrust deficit c (common_mode) and each motor's loss relative
        to it, ``loss`` = max(0, 1 - (1 - g_i) / (1 - c)). A detection when a motor's
        loss crosses ``detect_threshold``; a new detection when a detected fault's loss moves by
        more than ``detect_threshold`` from the value last announced (a fault that grows, 0.20
        -> 0.36, is announced again); cleared below ``clear_threshold``. The common deficit is
        announced once (motor 0, "thrust", the hover input over the maximum) when c has been
        above ``detect_threshold`` for THRUST_SETTLE_S, again only after it fell below
        ``clear_threshold``."""
        events = []
        th = self.cfg.detect_threshold
        loss = loss.tolist()
        for i in range(4):
            if self.detected[i] and loss[i] < self.cfg.clear_threshold:
                self.detected[i] = False
                events.append(Detection(i + 1, "clear"))
            elif loss[i] > th and (not self.detected[i] or abs(loss[i] - self.announced[i]) > th):
                self.detected[i] = True
                self.announced[i] = loss[i]
                events.append(Detection(i + 1, "detect", loss[i]))
        if c > th and self.thrust_low >= 0:         # periods above threshold; -1: announced
            self.thrust_low += 1
            if self.thrust_low * self.dt >= THRUST_SETTLE_S - 1e-9:
                self.thrust_low = -1
                events.append(Detection(0, "thrust", self.u0 / (self.p.pwm_input_max * (1.0 - c))))
        elif c < self.cfg.clear_threshold or (c <= th and self.thrust_low > 0):
            self.thrust_low = 0
        return tuple(events)

