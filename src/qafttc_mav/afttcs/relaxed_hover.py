"""Yaw given up after a motor loss: the relaxed hover and its reduced-attitude controller
(issue 17; not in the paper, whose faults stay inside the yaw-balanced envelope).

**The envelope.** Holding yaw, the pitch pair (motors 1, 2) and the roll pair (3, 4) must each
give half the lift and, for zero pitch and roll torque, each motor a quarter: a motor that can
give less than m g / 4 cannot be flown with yaw held. :func:`yaw_balance_limit` is the LOE at
which that happens, 1 - m g / (4 F-bar) (0.52 for the QBall-X4's 7.2 N motors).

**The relaxed hover** (Mueller and D'Andrea, "Stability and control of a quadrocopter despite the
complete loss of one, two, or three propellers", ICRA 2014; and "Relaxed hover solutions for
multicopters", IJRR 2016): give up the yaw torque. The faulted motor's pair flies at the
faulted motor's capacity, the other pair carries the rest; the yaw torque K_y (S_12 - S_34)
that is left spins the vehicle about its thrust axis until the rotational drag balances it
(r-bar = K_y (S_12 - S_34) / k6: about 8.5 rad/s at LOE 0.7). In the body frame this spinning
equilibrium is constant (omega-bar = r-bar e3, thrust along e3), so the attitude can be
linearised about it, as Mueller and D'Andrea do, with the thrust *direction* (reduced attitude)
instead of the full attitude:

- the desired thrust direction n (a world-frame unit vector, from the position loop) seen in the
  body frame, n_b = R^T n; a world-fixed vector moves in the body frame as n_b' = -omega x n_b,
  so about n_b = e3: n_x' = -q + r n_y, n_y' = p - r n_x;
- Euler's equations with the rotors' momentum h along e3 (vehicle/rigid_plant.py's model):
  I_x p' = L d_roll - q (r (I_z - I_y) + h) - L k4 p, I_y q' = L d_pitch + p (r (I_z - I_x) + h)
  - L k5 q, with d_roll = F3 - F4, d_pitch = F1 - F2;
- the motors' first-order lag (eq. 5) on d_roll and d_pitch.

A discrete LQR (ZOH: model/linear.discretize; scipy's discrete Riccati solver) on these six
states at the measured yaw rate r and rotor momentum h (gains cached on a grid) gives the
commanded thrust differences; the total thrust comes from a cascaded position loop (P on
position to a limited velocity, P on velocity to an acceleration, an integral on the position
error, the tilt limited), projected on the body's thrust axis. :func:`allocate` turns (total
thrust, d_roll, d_pitch) into four thrusts within each motor's capacity, attitude first (the
differences clipped to what each pair can give, then the total), the pair sums as close to equal
as the capacities allow (the least spin).

The model is the rigid body's: eq. 1's rotational rows (the ``nonlinear`` plant) have no
gyroscopic coupling and hold near hover only, so the hand-over is flown on ``plant: rigid_body``
(docs/design-choices.md, "Losing a motor: yaw given up").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from ..model.kinematics import euler_rates_to_body, rotation
from ..model.linear import discretize
from ..params import RotorParams, VehicleParams

SPIN = (-1.0, -1.0, 1.0, 1.0)   # each rotor's spin along body z (eq. 2: 1, 2 clockwise)
RATE_GRID = 0.25                 # rad/s: the LQR gains' grid in the yaw rate
MOMENTUM_GRID = 0.0025           # N m s: and in the rotors' momentum
GAMMA_CAP = 0.99                 # a capacity is read as at least (1 - this) F-bar (it stays > 0)
CAPACITY_TAU_S = 0.3             # the faulted motor's capacity learned with this time constant
DESPIN_GAIN = 2.0                # 1/s: the spin braked before the hand-back


@dataclass(frozen=True)
class RelaxedHoverConfig:
    """configs/afttcs.yaml's ``relaxed_hover``: when the companion hands over, and the gains."""

    enabled: bool                   # hand over at all (the rigid-body plant only: module doc)
    margin: float                   # hand over when gamma-hat > yaw_balance_limit - margin
    release: float                  # hand back when every gamma-hat < limit - margin - release
    hold_s: float                   # either condition held this long
    loss_window_s: float            # a sudden loss read from the body rates over this window
    loss_threshold: float           # at this statistic (loss_detector.py, chi-square units)
    q_rate: float                   # LQR weights: body rates p, q (1/(rad/s)^2)
    q_direction: float              # the thrust direction's error n_x, n_y
    q_thrust: float                 # the thrust differences (1/N^2)
    r_thrust: float                 # the commanded thrust differences (1/N^2)
    position_gain: float            # 1/s: position error -> velocity set-point
    velocity_gain: float            # 1/s: velocity error -> acceleration
    integral_gain: float            # 1/s^2 on the integral of the height error
    integral_limit_m: float         # |integral| <= this (m s)
    speed_max_mps: tuple[float, float]   # horizontal, vertical velocity set-point limits
    tilt_max_deg: float             # the thrust direction's tilt limit
    thrust_reserve: float           # below this times the weight, the faulted motor's opposite
    opposite_tilt_max_deg: float    # gives more than it, the spin axis tilted at most this

    def validate(self) -> None:
        if not 0.0 <= self.margin < 0.5:
            raise ValueError("margin", "must be within [0, 0.5)")
        if not 0.0 < self.release < 0.5:
            raise ValueError("release", "must be within (0, 0.5)")
        for name in ("hold_s", "loss_window_s", "loss_threshold", "q_rate", "q_direction",
                     "r_thrust", "position_gain", "velocity_gain", "integral_limit_m"):
            if not getattr(self, name) > 0:
                raise ValueError(name, "must be > 0")
        for name in ("q_thrust", "integral_gain"):
            if not getattr(self, name) >= 0:
                raise ValueError(name, "must be >= 0")
        if len(self.speed_max_mps) != 2 or min(self.speed_max_mps) <= 0:
            raise ValueError("speed_max_mps", "must be 2 entries > 0")
        if not self.thrust_reserve >= 0:
            raise ValueError("thrust_reserve", "must be >= 0")
        if not 0 <= self.opposite_tilt_max_deg < 30:
            raise ValueError("opposite_tilt_max_deg", "must be within [0, 30) deg")
        if not 0 < self.tilt_max_deg < 60:
            raise ValueError("tilt_max_deg", "must be within (0, 60) deg")


def yaw_balance_limit(p: VehicleParams) -> float:
    """The LOE beyond which a motor cannot give a quarter of the weight: 1 - m g / (4 F-bar)."""
    return 1.0 - p.mass_kg * p.gravity_mps2 / (4.0 * p.thrust_max_n)


def attitude_model(p: VehicleParams, r: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The continuous (A, B) of the six states (p, q, n_x, n_y, d_roll, d_pitch) about the
    spinning equilibrium at yaw rate ``r`` with rotor momentum ``h`` (module doc); inputs the
    commanded (d_roll, d_pitch)."""
    ix, iy, iz, L, w = p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2, p.arm_length_m, p.motor_bandwidth_radps
    k4, k5, _ = p.drag_rotational
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 0], A[0, 1], A[0, 4] = -L * k4 / ix, -(r * (iz - iy) + h) / ix, L / ix
    A[1, 1], A[1, 0], A[1, 5] = -L * k5 / iy, (r * (iz - ix) + h) / iy, L / iy
    A[2, 1], A[2, 3] = -1.0, r
    A[3, 0], A[3, 2] = 1.0, -r
    A[4, 4] = A[5, 5] = -w
    B[4, 0] = B[5, 1] = w
    return A, B


def motor_period(p: VehicleParams, thrusts: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The thrusts one period on (eq. 5-6 discretised: the first-order lag towards ``target``,
    N, the thrust-rate limits, [0, F-bar])."""
    lag = 1.0 - math.exp(-p.motor_bandwidth_radps * p.dt_s)
    step = np.clip(lag * (target - thrusts), p.thrust_rate_min_nps * p.dt_s,
                   p.thrust_rate_max_nps * p.dt_s)
    return np.clip(thrusts + step, 0.0, p.thrust_max_n)


def allocate(total: float, d_roll: float, d_pitch: float, cap: np.ndarray,
             yaw: float = 0.0) -> np.ndarray:
    """Four thrusts F_i in [0, cap_i] for the total ``total``, F3 - F4 = ``d_roll`` and F1 - F2
    = ``d_pitch``, attitude first: each difference is clipped to what its pair can give at
    all ([-cap_2, cap_1], [-cap_4, cap_3]), then the total to what the pairs can give with
    those differences, and the pair sums S_12, S_34 are chosen as close to S_12 - S_34 =
    ``yaw`` (N: the yaw torque over K_y; 0, the least spin) as the capacities allow."""
    c1, c2, c3, c4 = (float(v) for v in cap)
    dp = min(max(d_pitch, -c2), c1)
    dr = min(max(d_roll, -c4), c3)
    lo12, hi12 = abs(dp), min(2.0 * c1 - dp, 2.0 * c2 + dp)
    lo34, hi34 = abs(dr), min(2.0 * c3 - dr, 2.0 * c4 + dr)
    t = min(max(total, lo12 + lo34), hi12 + hi34)
    s12 = min(max(0.5 * (t + yaw), lo12, t - hi34), hi12, t - lo34)
    s34 = t - s12
    return np.array([(s12 + dp) / 2, (s12 - dp) / 2, (s34 + dr) / 2, (s34 - dr) / 2])


class RelaxedHover:
    """The reduced-attitude controller (module doc). :meth:`start` at the hand-over with the
    ATSKF's thrust estimates, then :meth:`step` once per control period."""

    def __init__(self, p: VehicleParams, cfg: RelaxedHoverConfig, rotor: RotorParams | None = None):
        self.p, self.cfg = p, cfg
        rotor = rotor if rotor is not None else RotorParams(inertia_kgm2=0.0)
        self.jr, self.kt = rotor.inertia_kgm2, rotor.thrust_coeff_nps2
        self.Q = np.diag([cfg.q_rate, cfg.q_rate, cfg.q_direction, cfg.q_direction,
                          cfg.q_thrust, cfg.q_thrust])
        self.R = cfg.r_thrust * np.eye(2)
        self._gains: dict[tuple[float, float], tuple] = {}
        self.F = np.zeros(4)
        self.integral = np.zeros(3)
        self.spin = 0.0                  # the last period's yaw rate (rad/s, body z)
        self.cap = np.full(4, p.thrust_max_n)
        self.motor = 0                   # the faulted motor (0-based) whose capacity is learned
        self._predicted: np.ndarray | None = None   # this period's (p, q) as the model predicts
        self._commanded = np.zeros(4)                # the last period's inputs
        self.despin = False              # brake the spin (the fault has cleared: hand-back)

    def gain(self, r: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The LQR gain (2 x 6) at the yaw rate ``r`` and the rotors' momentum ``h`` (on the
        grids RATE_GRID, MOMENTUM_GRID), and the discrete model (A_d, B_d) it is designed on."""
        key = (round(r / RATE_GRID) * RATE_GRID, round(h / MOMENTUM_GRID) * MOMENTUM_GRID)
        found = self._gains.get(key)
        if found is None:
            p = self.p
            A, B = attitude_model(p, *key)
            Ad, Bd = discretize(A, B, p.dt_s)          # ZOH (scipy.signal's, bit for bit)
            P = solve_discrete_are(Ad, Bd, self.Q, self.R)
            K = np.linalg.solve(self.R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
            found = self._gains[key] = (K, Ad, Bd)
        return found

    def momentum(self) -> float:
        """The rotors' angular momentum along body z at the model's thrusts (N m s)."""
        om = np.sqrt(np.maximum(self.F, 0.0) / self.kt)
        return self.jr * float(np.dot(SPIN, om))

    def start(self, thrusts: np.ndarray, cap: np.ndarray, motor: int) -> None:
        """Begin from the thrusts the filter estimates (N), the capacities ``cap`` (N: the
        thrust each motor gives at u_max) with the faulted ``motor``'s (0-based) to be learned,
        the integral at zero."""
        self.F = np.clip(np.asarray(thrusts, dtype=float), 0.0, self.p.thrust_max_n)
        self.cap = np.asarray(cap, dtype=float).copy()
        self.motor = motor
        self.integral[:] = 0.0
        self._predicted = None
        self.despin = False

    def learn_capacity(self, om: np.ndarray) -> None:
        """The faulted motor's capacity from the body rates: the rates the model predicted for
        this period against the measured ones give the thrust difference the model is missing
        on each pair (I_x dp / (L dt) on the roll pair, I_y dq / (L dt) on the pitch pair); the
        faulted motor's share of it moves its capacity (time constant CAPACITY_TAU_S)."""
        if self._predicted is None or self._commanded[self.motor] <= 0.0:
            return                              # nothing to learn from a motor that is off
        p = self.p
        miss = (om[:2] - self._predicted) / (p.arm_length_m * p.dt_s)
        miss *= (p.ixx_kgm2, p.iyy_kgm2)                  # N: d_roll's, d_pitch's
        share = (miss[1], -miss[1], miss[0], -miss[0])[self.motor]
        top = p.thrust_max_n
        self.cap[self.motor] = min(max(self.cap[self.motor] + p.dt_s / CAPACITY_TAU_S * share,
                                       0.0), top)

    def offset(self, cap: np.ndarray, r: float, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The equilibrium (u-bar: d_roll, d_pitch; x-bar: the six states) the attitude is
        regulated about. Zero (the module doc's) unless the capacities leave less than
        ``thrust_reserve`` times the weight with the faulted pair balanced (a stopped motor: two
        motors carry 1.05 times the weight): then the faulted motor's opposite gives Delta more
        than it, its pair's difference -/+ Delta, balanced by the gyroscopic torque of a spin
        axis tilted from the body's z (Mueller and D'Andrea, IJRR 2016: a relaxed hover's
        angular velocity need not be along the thrust): at p' = q' = 0, L d_roll = L k4 p +
        q (r (I_z - I_y) + h), L d_pitch = L k5 q - p (r (I_z - I_x) + h), and the thrust
        direction at rest in the body, n = (p, q) / r. Delta is the thrust short of the reserve,
        at most what tilts the spin axis ``opposite_tilt_max_deg`` from body z."""
        p, c = self.p, self.cfg
        m = self.motor
        pair = (0, 1) if m < 2 else (2, 3)
        other = pair[1] if m == pair[0] else pair[0]
        balanced = 2.0 * cap[m] + sum(cap[i] for i in range(4) if i not in pair)
        short = c.thrust_reserve * p.mass_kg * p.gravity_mps2 - balanced
        ix, iy, iz, L = p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2, p.arm_length_m
        k4, k5, _ = p.drag_rotational
        cx, cy = r * (iz - iy) + h, r * (iz - ix) + h        # the gyroscopic couplings
        tilt = math.tan(math.radians(c.opposite_tilt_max_deg))
        # |n| = |p| / |r| <= tilt with p = L Delta / |c_y| (d_pitch's row; d_roll's alike)
        room = tilt * abs(r) * abs(cy if m < 2 else cx) / L
        delta = min(max(short, 0.0), room, max(cap[other] - cap[m], 0.0))
        if delta <= 0.0 or abs(r) < 1.0:
            return np.zeros(2), np.zeros(6)
        d = -delta if m == pair[0] else delta           # F_m - F_other, or F_other - F_m
        u_bar = np.array([d, 0.0]) if m >= 2 else np.array([0.0, d])
        M = np.array([[L * k4, cx], [-cy, L * k5]])
        pq = np.linalg.solve(M, L * u_bar)
        return u_bar, np.array([pq[0], pq[1], pq[0] / r, pq[1] / r, u_bar[0], u_bar[1]])

    def step(self, y: np.ndarray, r: np.ndarray, grounded: bool = False) -> np.ndarray:
        """The PWM inputs for the measured x_p ``y`` (12) and the set-point ``r`` (x, y, z; its
        heading is not flown). ``grounded``: the vehicle stands on the ground; the thrust is
        asked for straight up (the ground holds the attitude: a tilted thrust direction only
        turns thrust into a torque against it, and two motors lift just 1.05 times the weight)."""
        p, c = self.p, self.cfg
        dt = p.dt_s
        phi, theta, psi = y[6], y[8], y[10]
        R = rotation(phi, theta, psi)
        om = np.array(euler_rates_to_body(phi, theta, y[7], y[9], y[11]))
        self.spin = float(om[2])
        pos, vel = y[[0, 2, 4]], y[[1, 3, 5]]
        err = np.asarray(r[:3], dtype=float) - pos
        if grounded:
            err[:2] = 0.0
        v_set = c.position_gain * err
        vh, vz = c.speed_max_mps
        n_h = math.hypot(v_set[0], v_set[1])
        free = np.array([n_h <= vh, n_h <= vh, abs(v_set[2]) <= vz])
        if n_h > vh:
            v_set[:2] *= vh / n_h
        v_set[2] = min(max(v_set[2], -vz), vz)
        # the integral only while its axis's velocity set-point is not limited (no wind-up
        # over a long move), and within its bound
        self.integral = np.clip(self.integral + np.where(free, err * dt, 0.0),
                                -c.integral_limit_m, c.integral_limit_m)
        acc = c.velocity_gain * (v_set - vel)
        acc[2] += c.integral_gain * self.integral[2]     # a thrust error; body-fixed ones turn
        acc += np.array(p.drag_translational_nspm) / p.mass_kg * vel
        acc[2] = max(acc[2] + p.gravity_mps2, 0.2 * p.gravity_mps2)
        self.learn_capacity(om)
        cap = np.maximum(self.cap, (1.0 - GAMMA_CAP) * p.thrust_max_n)
        h = self.momentum()
        u_bar, x_bar = self.offset(cap, self.spin, h)
        a_h = math.hypot(acc[0], acc[1])
        a_max = acc[2] * math.tan(math.radians(c.tilt_max_deg))
        if a_h > a_max:
            acc[:2] *= a_max / a_h
        n = acc / np.linalg.norm(acc)
        n_b = R.T @ n
        total = p.mass_kg * float(acc @ R[:, 2])
        X = np.array([om[0], om[1], n_b[0], n_b[1], self.F[2] - self.F[3], self.F[0] - self.F[1]])
        K, Ad, Bd = self.gain(self.spin, h)
        d_roll, d_pitch = u_bar - K @ (X - x_bar)
        yaw = 0.0
        if self.despin:                  # yaw torque against the spin, as much as there is
            yaw = -DESPIN_GAIN * p.izz_kgm2 * self.spin / p.yaw_moment_coeff_m
        want = allocate(total, d_roll, d_pitch, cap, yaw)
        u = np.clip(want / cap * p.pwm_input_max, 0.0, p.pwm_input_max)
        # the motors as the model has them, for the next period's thrust differences
        self.F = motor_period(p, self.F, cap * u / p.pwm_input_max)
        done = np.array([want[2] - want[3], want[0] - want[1]])
        self._predicted = (Ad @ X + Bd @ done)[:2]
        self._commanded = u
        return u


__all__ = ["RelaxedHover", "RelaxedHoverConfig", "allocate", "attitude_model", "motor_period",
           "yaw_balance_limit"]
