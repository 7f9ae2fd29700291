"""The simulated vehicle: integrates eq. 1-2 and 5-6 with RK4, applies LOE faults (eq. 8), model
uncertainty, ground contact, crash detection and measurement noise.

Model uncertainty ("delta A = s A", s = -0.4 in scenario 1) is defined on the linear model. Two
realisations are offered:

- ``plant="linear"``: the linear model of eq. 9 with A_a replaced by (1 + s) A_a exactly, plus the
  motor limits of eq. 5-6, gravity trim and ground contact.
- ``plant="nonlinear"`` (default): eq. 1 with the *physical* parameters behind the non-kinematic
  entries of A_a scaled by (1 + s): the tilt-to-horizontal-acceleration coupling (the g entries of
  A_p), the rotational accelerations per unit thrust (L/I_x, L/I_y, K_y/I_z: the inertias become
  I/(1 + s)), and the motor bandwidth omega -> (1 + s) omega (a slower motor; its DC gain K is
  kept, so K omega in B_a scales too). Not realised: the kinematic unit entries (velocity is the
  derivative of position) and the 1/m entries, because scaling the mass changes the hover trim
  (the G g term of Remark 1 that the paper discards) and would leave too little thrust margin.
- ``plant="rigid_body"``: the rigid body with quaternion attitude, Euler's equations and the
  rotors' gyroscopic terms (vehicle/rigid_plant.py), for flight far from hover; delta A and the
  other uncertainty as on the nonlinear plant (the same physical parameters, the same tilt
  coupling). Its own state is ``rigid.s``; ``x`` is the x_a derived from it after every step
  (read it; writing it does not move the vehicle).
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from ..faults import apply_loe
from ..model.linear import actuator_model, uncertain
from ..params import VehicleConfig, VehicleParams
from ..statevec import IF, IPHI, IPHID, IPSID, ITH, ITHD, IXD, IYD, IZ, IZD, NA, NP, VehicleState
from ..uncertainty import Uncertainty
from .dynamics import motor_thrust_rate, rk4_step
from .kernels import control_period, pack_params
from .rigid_plant import RigidBody, pack_rigid

log = logging.getLogger(__name__)

PLANT_KINDS = ("nonlinear", "linear", "rigid_body")
PHYSICAL_KINDS = ("nonlinear", "rigid_body")     # eq. 1's parameters carry the uncertainty


def realise_uncertainty(p: VehicleParams, delta_a: float) -> VehicleParams:
    """The nonlinear plant's physical parameters for delta A = delta_a * A (see module doc)."""
    s = 1.0 + delta_a
    return dataclasses.replace(
        p, ixx_kgm2=p.ixx_kgm2 / s, iyy_kgm2=p.iyy_kgm2 / s, izz_kgm2=p.izz_kgm2 / s,
        motor_bandwidth_radps=p.motor_bandwidth_radps * s)


class Plant:
    """One vehicle. ``step(u)`` advances one control period with PWM inputs ``u`` held (ZOH)."""

    def __init__(self, cfg: VehicleConfig, *, delta_a: float = 0.0, kind: str = "nonlinear",
                 seed: int = 0, initial: VehicleState | None = None,
                 uncertainty: Uncertainty | None = None):
        if kind not in PLANT_KINDS:
            raise ValueError(f"plant kind must be one of {PLANT_KINDS}, got {kind!r}")
        if uncertainty is not None and delta_a not in (0.0, uncertainty.delta_a):
            raise ValueError("give delta_a either alone or in the uncertainty, not both")
        truth = uncertainty if uncertainty is not None else Uncertainty(delta_a=delta_a)
        _check_delta_a(truth.delta_a)
        self.cfg = cfg
        self.kind = kind
        self.uncertainty = truth
        self._realise()
        p = self.params
        self._sigma = np.array(cfg.noise.state_sigma())
        self._rng = np.random.default_rng(seed)
        if initial is None:
            initial = VehicleState.hover((0.0, 0.0, 1.0), p.hover_thrust_n)
        self.x = initial.to_array()
        self.rigid = RigidBody(self.x) if kind == "rigid_body" else None
        self.t = 0.0
        self.step_count = 0
        self.gamma = np.zeros(4)
        self.u_applied = np.zeros(4)
        self.crashed = False
        self.crash_reason = ""
        self.on_ground = self.x[IZ] <= 0.0

    def reconfigure(self, vehicle: VehicleParams | None = None, delta_a: float | None = None,
                    noise=None) -> None:
        """Change physical parameters, uncertainty or noise in flight (the state is kept)."""
        if vehicle is not None:
            self.cfg = dataclasses.replace(self.cfg, vehicle=vehicle)
        if noise is not None:
            self.cfg = dataclasses.replace(self.cfg, noise=noise)
            self._sigma = np.array(noise.state_sigma())
        if delta_a is not None:
            _check_delta_a(delta_a)
            self.uncertainty = dataclasses.replace(self.uncertainty, delta_a=delta_a)
        self._realise()

    @property
    def delta_a(self) -> float:
        return self.uncertainty.delta_a

    def _realise(self) -> None:
        """The truth's parameters from the nominal ones and the uncertainty: the nonlinear
        plant's physical parameters, or the linear plant's matrices and constant forcing."""
        u, nominal = self.uncertainty, self.cfg.vehicle
        truth = u.physical(nominal)
        self.nominal = nominal
        physical = self.kind in PHYSICAL_KINDS
        self.params = realise_uncertainty(truth, u.delta_a) if physical else truth
        self.horizontal_coupling = 1.0 + u.delta_a if physical else 1.0
        self._h = self.params.dt_s / self.params.physics_substeps
        self._packed = None
        self._fmax = truth.thrust_max_n * np.asarray(truth.motor_thrust_scale)
        if self.kind == "linear":
            self._A, self._B, self._c = linear_truth(nominal, truth, u.delta_a)

    # -- faults -----------------------------------------------------------------------------
    def set_loe(self, motor: int, loe: float) -> None:
        """Set gamma of motor ``motor`` (1-based) at once (eq. 8)."""
        if motor not in (1, 2, 3, 4) or not 0.0 <= loe <= 1.0 or math.isnan(loe):
            raise ValueError(f"invalid fault motor={motor} loe={loe}")
        self.gamma[motor - 1] = loe

    # -- dynamics ---------------------------------------------------------------------------
    def _linear_derivative(self, t, x, u_eff):
        p = self.nominal
        dev = x.copy()
        dev[IF] -= p.hover_thrust_n
        xd = self._A @ dev + self._B @ (u_eff - p.hover_input) + self._c
        for i in range(4):  # eq. 5-6 limits on the thrust states
            xd[12 + i] = _limit_rate(xd[12 + i], x[12 + i], p, self._fmax[i])
        return xd

    def step(self, u: np.ndarray) -> None:
        """Advance one control period (``physics_substeps`` RK4 steps) with inputs ``u`` held."""
        p = self.params
        umax = p.pwm_input_max
        ua = np.asarray(u, dtype=float)
        if ua.shape != (4,):
            raise ValueError(f"expected 4 motor inputs, got shape {ua.shape}")
        if self.kind == "nonlinear":
            # the compiled period (kernels.py), the inputs' clamp and eq. 8 included
            event, value, self.on_ground = control_period(
                self.x, ua, self.gamma, umax, self.u_applied, self._kernel_params(),
                self.horizontal_coupling, self._h, p.physics_substeps, self.crashed)
            self.t += p.physics_substeps * self._h
            self._kernel_event(event, value)
        elif self.rigid is not None:
            # the compiled rigid-body period (rigid_plant.py): the same inputs' clamp, eq. 8,
            # contact and crash rules; self.x is its x_a
            event, value, self.on_ground = self.rigid.period(
                self.x, ua, self.gamma, umax, self.u_applied, self._kernel_params(),
                self.horizontal_coupling, self._h, p.physics_substeps, self.crashed)
            self.t += p.physics_substeps * self._h
            self._kernel_event(event, value)
        else:
            # the linear plant (eq. 9 with delta A exactly), in Python
            # NaN -> 0 (motor off), then clamp to [0, u_max]; a crashed vehicle's motors are off
            self.u_applied[:] = 0.0 if self.crashed else \
                np.where(np.isnan(ua), 0.0, np.clip(ua, 0.0, umax))
            u_eff = apply_loe(self.u_applied, self.gamma)                 # eq. 8
            for _ in range(p.physics_substeps):
                self.x = rk4_step(self._linear_derivative, self.t, self.x, self._h, u_eff)
                np.clip(self.x[IF], 0.0, self._fmax, out=self.x[IF])
                self._contact(self.x)
                self.t += self._h
        self.step_count += 1
        self.t = self.step_count * p.dt_s  # no drift of the clock

    def _contact(self, x) -> None:
        """Ground contact and crash detection on the state ``x`` (array or list), in place."""
        tilt = max(abs(x[IPHI]), abs(x[ITH]))
        if not self.crashed and tilt > self.params.crash_tilt_rad:
            self._crash(f"tilt {math.degrees(tilt):.0f} deg")
        if x[IZ] < 0.0:
            speed = -x[IZD]
            if not self.crashed and speed > self.params.crash_speed_mps:
                self._crash(f"touch-down at {speed:.2f} m/s")
            x[IZ] = 0.0
            x[IZD] = max(x[IZD], 0.0)
            x[IXD] = x[IYD] = 0.0
            x[IPHI] = x[ITH] = x[IPHID] = x[ITHD] = x[IPSID] = 0.0
            self.on_ground = True
        else:
            self.on_ground = x[IZ] <= 0.0
        if self.crashed:
            for i in range(12, 16):
                x[i] = 0.0

    def _kernel_params(self) -> np.ndarray:
        """The parameters packed for the compiled period (once)."""
        if self._packed is None:
            self._packed = pack_rigid(self.params, self.cfg.rotor) if self.kind == "rigid_body" \
                else pack_params(self.params)
        return self._packed

    def _kernel_event(self, event: int, value: float) -> None:
        """A crash reported by the compiled period (its event code and value)."""
        if event == 1:
            self._crash(f"tilt {math.degrees(value):.0f} deg")
        elif event == 2:
            self._crash(f"touch-down at {value:.2f} m/s")

    def _crash(self, reason: str) -> None:
        self.crashed = True
        self.crash_reason = reason
        log.warning("vehicle crashed at t=%.2f s: %s", self.t, reason)

    # -- outputs ----------------------------------------------------------------------------
    def measure(self) -> np.ndarray:
        """The measured 12-state x_p (eq. 4 ordering) with white noise as configured."""
        return self.x[:NP] + self._sigma * self._rng.standard_normal(NP)

    def noise(self, n: int) -> np.ndarray:
        """The measurement noise of the next ``n`` measurements, drawn at once (the same numbers
        as ``n`` calls of :meth:`measure` draw; :meth:`measured` adds one row)."""
        return self._sigma * self._rng.standard_normal((n, NP))

    def measured(self, noise_row: np.ndarray) -> np.ndarray:
        """:meth:`measure` with its noise drawn before (a row of :meth:`noise`)."""
        return self.x[:NP] + noise_row

    # -- the compiled flight loop (sim/loop.py) ----------------------------------------------
    def stretch_args(self) -> tuple | None:
        """The arguments of vehicle.kernels.control_period after x, u, gamma and u_applied
        (umax, parameters, coupling, h, substeps) and the rigid body's own state (empty for the
        nonlinear plant: sim/loop.fly_stretch flies the period of the plant it is given), or
        None when the plant has no compiled period (the linear plant)."""
        if self.kind == "linear":
            return None
        p = self.params
        rigid = self.rigid.s if self.rigid is not None else np.empty(0)
        return (p.pwm_input_max, self._kernel_params(), self.horizontal_coupling, self._h,
                p.physics_substeps, rigid)

    def after_stretch(self, periods: int, event: int, value: float, on_ground: bool) -> None:
        """The bookkeeping of :meth:`step` for ``periods`` periods flown by the compiled loop,
        the last one's crash event (control_period's) included."""
        p = self.params
        self.on_ground = on_ground
        self.t = (self.step_count + periods - 1) * p.dt_s + p.physics_substeps * self._h
        self._kernel_event(event, value)
        self.step_count += periods
        self.t = self.step_count * p.dt_s

    def truth(self) -> VehicleState:
        return VehicleState.from_array(self.x)

    @property
    def thrust_n(self) -> np.ndarray:
        return self.x[IF].copy()


def _check_delta_a(delta_a: float) -> None:
    if not -0.9 < delta_a < 1.0:
        raise ValueError(f"delta_a must be within (-0.9, 1), got {delta_a}")


def linear_truth(nominal: VehicleParams, truth: VehicleParams, delta_a: float):
    """The linear plant (eq. 9) of the truth's parameters about the nominal hover trim: (A, B, c)
    with x_dot = A x + B (u - u_h) + c, x the deviation from the nominal trim. A is eq. 7's of the
    truth (its mass, inertias) with the centre of gravity's moments (roll -cy U1, pitch +cx U1)
    and then (1 + delta_a) A; B carries each motor's thrust scale; c is what the nominal trim
    leaves unbalanced: gravity against the nominal hover thrust (g (m / m_true - 1)), the
    offset's moments of it, and each motor's thrust scale at the trim input. All zero, and A and
    B eq. 7's exactly, on the nominal vehicle."""
    lin = actuator_model(truth)
    A = lin.A.copy()
    cx, cy = truth.cog_offset_m
    A[IPHID, IF] -= cy / truth.ixx_kgm2
    A[ITHD, IF] += cx / truth.iyy_kgm2
    A = uncertain(dataclasses.replace(lin, A=A), delta_a).A
    scale = np.asarray(truth.motor_thrust_scale)
    B = lin.B * scale[None, :]
    c = np.zeros(NA)
    lift = 4.0 * nominal.hover_thrust_n
    c[IZD] = nominal.gravity_mps2 * (nominal.mass_kg / truth.mass_kg - 1.0)
    c[IPHID] = -cy * lift / truth.ixx_kgm2
    c[ITHD] = cx * lift / truth.iyy_kgm2
    c[IF] = (nominal.motor_bandwidth_radps * nominal.thrust_gain_n * nominal.hover_input
             * (scale - 1.0))
    return A, B, c


def _limit_rate(fd: float, thrust: float, p: VehicleParams, fmax: float) -> float:
    fd = min(max(fd, p.thrust_rate_min_nps), p.thrust_rate_max_nps)
    if (thrust >= fmax and fd > 0) or (thrust <= 0 and fd < 0):
        return 0.0
    return fd


__all__ = ["Plant", "PLANT_KINDS", "PHYSICAL_KINDS", "realise_uncertainty", "motor_thrust_rate",
           "NA"]
