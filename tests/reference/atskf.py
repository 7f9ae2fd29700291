"""The ATSKF (eq. 12-29) in numpy, for any C and Q^gamma: the reference the compiled cycle
(src/qafttc_mav/afttcs/atskf_kernel.py) is checked against, and itself checked against
filterpy's augmented-state Kalman filter (tests/test_atskf.py). The module doc of
src/qafttc_mav/afttcs/atskf.py has the equations and the reading of eq. 15."""

from __future__ import annotations

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.optimize import lsq_linear

from qafttc_mav.afttcs.atskf import ATSKFConfig
from qafttc_mav.afttcs.atskf_kernel import GAMMA_HI, GAMMA_LO, N_GAMMA


def project_box(g: np.ndarray, Pg: np.ndarray) -> np.ndarray:
    """argmin (gamma - g)^T Pg^-1 (gamma - g) with the first N_GAMMA entries (the faults) in
    [GAMMA_LO, GAMMA_HI] and the rest (the RBFNN's weights) free (estimate projection), as a
    bounded least-squares problem: with Pg = L L^T it is min |L^-1 gamma - L^-1 g|^2."""
    b = min(len(g), N_GAMMA)
    if np.all((g[:b] >= GAMMA_LO) & (g[:b] <= GAMMA_HI)):
        return g
    lo = np.full(len(g), -np.inf)
    hi = np.full(len(g), np.inf)
    lo[:b], hi[:b] = GAMMA_LO, GAMMA_HI
    Linv = solve_triangular(cholesky(Pg, lower=True), np.eye(len(g)), lower=True)
    return lsq_linear(Linv, Linv @ g, bounds=(lo, hi), method="bvls", tol=1e-14).x


def adapted_eigen(P_gamma: np.ndarray, alpha_min: float, alpha_max: float):
    """Eigenvectors and floored eigenvalues of P^gamma_{k|k} (eq. 15, see module doc)."""
    alpha, vecs = np.linalg.eigh(P_gamma)
    low = alpha <= alpha_max
    alpha = np.where(low, alpha_min + alpha * (alpha_max - alpha_min) / alpha_max, alpha)
    return alpha, vecs


def adapt_covariance(P_gamma: np.ndarray, alpha_min: float, alpha_max: float) -> np.ndarray:
    """Eq. 15 without Q^gamma: floor the small eigenvalues of P^gamma_{k|k} (see module doc)."""
    alpha, vecs = adapted_eigen(P_gamma, alpha_min, alpha_max)
    return (vecs * alpha) @ vecs.T


class ATSKF:
    """The filter state and its step, in numpy for any C and Q^gamma. After each step it keeps
    (filterpy habit) the residual ``r``, its covariance ``S`` (the fault filter's innovation
    covariance H P H^T + S-bar) and the gains ``K_x``, ``K_gamma``."""

    def __init__(self, A, B, C, cfg: ATSKFConfig, x0=None, gamma0=None, n_extra=0,
                 p0_extra=0.0):
        """``n_extra`` bias entries after the faults (the RBFNN's weights), initial variance
        ``p0_extra``."""
        self.bounded = True             # eq. 17's estimate projected onto its range (the product's)
        self.A, self.B, self.C = (np.ascontiguousarray(m, dtype=float) for m in (A, B, C))
        n, p = self.B.shape
        p += n_extra
        self.n, self.p = n, p
        self.cfg = cfg
        self.Q = np.diag(cfg.q_state) if len(cfg.q_state) == n else np.eye(n) * cfg.q_state[0]
        self.R = np.diag(cfg.r_meas)
        self.Qg = cfg.q_gamma * np.eye(p)
        self.x_bar = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
        self.gamma = np.zeros(p) if gamma0 is None else np.array(gamma0, dtype=float)
        self.Px = cfg.p0_state * np.eye(n)
        self.Pg = np.diag([cfg.p0_gamma] * (p - n_extra) + [p0_extra] * n_extra)
        self.V = np.zeros((n, p))
        self.r = np.zeros(self.C.shape[0])
        self.S = np.zeros((self.C.shape[0],) * 2)
        self.K_x = np.zeros((n, self.C.shape[0]))
        self.K_gamma = np.zeros((p, self.C.shape[0]))
        self._I_n = np.eye(n)
        self._I_p = np.eye(p)
        self._no_forcing = np.zeros(n)

    @classmethod
    def with_covariances(cls, A, B, C, Q, R, Qg, P0x, P0g, x0, gamma0, adaptive=False,
                         alpha_min=1e-4, alpha_max=1e-2):
        """Full-matrix constructor (tests, and users with correlated noise); unbounded: the
        two-stage filter that equals the augmented Kalman filter."""
        n, p = np.asarray(B).shape
        cfg = ATSKFConfig(tuple(np.diag(Q)) if n == 16 else (1.0,) * 16, tuple(np.diag(R)),
                          1.0, 1.0, 1.0, adaptive, alpha_min, alpha_max)
        f = cls.__new__(cls)
        f.bounded = False
        f.A, f.B, f.C = (np.ascontiguousarray(m, dtype=float) for m in (A, B, C))
        f.n, f.p, f.cfg = n, p, cfg
        f.Q, f.R, f.Qg = (np.ascontiguousarray(m, dtype=float) for m in (Q, R, Qg))
        f.x_bar, f.gamma = np.array(x0, dtype=float), np.array(gamma0, dtype=float)
        f.Px, f.Pg = np.array(P0x, dtype=float), np.array(P0g, dtype=float)
        f.V = np.zeros((n, p))
        m = f.C.shape[0]
        f.r, f.S = np.zeros(m), np.zeros((m, m))
        f.K_x, f.K_gamma = np.zeros((n, m)), np.zeros((p, m))
        f._I_n, f._I_p = np.eye(n), np.eye(p)
        f._no_forcing = np.zeros(n)
        return f

    @property
    def x(self) -> np.ndarray:
        """Eq. 28: compensated state estimate."""
        return self.x_bar + self.V @ self.gamma

    @property
    def P(self) -> np.ndarray:
        """Eq. 29: covariance of the compensated state estimate."""
        return self.V @ self.Pg @ self.V.T + self.Px

    def _selection(self):
        """A slice or index array if C selects state entries (rows of the identity), else None;
        and whether Q^gamma is a multiple of I (then eq. 15's eigenvectors also invert
        P^gamma_{k+1|k})."""
        sel = getattr(self, "_sel", False)
        if sel is False:
            rows = []
            for row in self.C:
                nz = np.flatnonzero(row)
                if len(nz) != 1 or row[nz[0]] != 1.0:
                    rows = None
                    break
                rows.append(int(nz[0]))
            if rows is not None and rows == list(range(rows[0], rows[0] + len(rows))):
                sel = slice(rows[0], rows[0] + len(rows))
            else:
                sel = np.array(rows) if rows is not None else None
            self._sel = sel
            q = self.Qg[0, 0]
            self._qg_scalar = float(q) if np.array_equal(self.Qg, q * np.eye(self.p)) else None
        return sel

    def step(self, u: np.ndarray, y_next: np.ndarray, E: np.ndarray, A: np.ndarray | None = None,
             Q: np.ndarray | None = None, f: np.ndarray | None = None,
             learn: bool = True) -> None:
        """One cycle: predict with the input ``u`` applied over [k, k+1] and its fault matrix
        ``E`` = E_k (eq. 10, -B U_k), then correct with the measurement ``y_next`` = y_{k+1}.

        ``A`` and ``Q`` replace A_k and Q^x_k for this step only (eq. 12 allows both to vary with
        k: the controller schedules A_k on the heading and raises Q^x_k where it knows its input
        model is wrong). ``f`` is a known forcing added to the state prediction of eq. 19 (the
        controller's remainder of eq. 1 beyond its linearisation); the covariances are those of
        the linear model, as in an extended Kalman filter. Unless ``learn``, the fault filter is
        not corrected (gamma kept, P^gamma predicted only, K_gamma 0).

        When C selects state entries (the measurement is part of the state, as here), products
        with C are row/column selections: the same equations with fewer operations."""
        sel = self._selection()
        A = self.A if A is None else A
        Q = self.Q if Q is None else Q
        f = self._no_forcing if f is None else np.asarray(f, dtype=float)
        self._reference_step(u, y_next, E, A, Q, f, sel, learn)

    def predict(self, u: np.ndarray, E: np.ndarray, A: np.ndarray | None = None,
                Q: np.ndarray | None = None, f: np.ndarray | None = None) -> None:
        """Eq. 14-15, 19-20, 24-25 without a measurement: a control period whose state never
        arrived (a lost packet). The fault estimate keeps its value (eq. 14), its covariance
        grows (eq. 15), and the state estimate is propagated with the input the vehicle applied.
        The next :meth:`step` corrects both."""
        A = self.A if A is None else A
        Q = self.Q if Q is None else Q
        f = self._no_forcing if f is None else np.asarray(f, dtype=float)
        Pg_pred, V_pred, self.x_bar, Px_pred = self._prediction(u, E, A, Q, f)
        self.Px = 0.5 * (Px_pred + Px_pred.T)
        self.Pg = 0.5 * (Pg_pred + Pg_pred.T)
        self.V = np.ascontiguousarray(V_pred)   # C-ordered, as the compiled step expects

    def _prediction(self, u, E, A, Q, f):
        """Eq. 14-15, 19-20, 24-25: (P^gamma_{k+1|k}, V_{k+1|k}, x-bar_{k+1|k}, P^x_{k+1|k})."""
        self._selection()                       # caches whether Q^gamma is q I
        Pg_kk = self.Pg
        # fault filter prediction, eq. 14-15
        if self.p > N_GAMMA and self._qg_scalar is not None:
            # the faults' block as below, the RBFNN's weights' variances floored alike
            # (atskf_kernel._prediction)
            q = N_GAMMA
            Pg_pred = Pg_kk.copy()
            if self.cfg.adaptive:
                Pg_pred[:q, :q] = adapt_covariance(Pg_kk[:q, :q], self.cfg.alpha_min,
                                                   self.cfg.alpha_max)
                d = np.diag(Pg_kk)[q:]
                low = d <= self.cfg.alpha_max
                d2 = np.where(low, self.cfg.alpha_min + d * (self.cfg.alpha_max - self.cfg.alpha_min)
                              / self.cfg.alpha_max, d)
                Pg_pred[q:, q:] += np.diag(d2 - d)
            Pg_pred = Pg_pred + self._qg_scalar * np.eye(self.p)
            Pg_pred_inv = np.linalg.inv(Pg_pred)
        elif self.cfg.adaptive and self._qg_scalar is not None:
            # P_pred = E diag(alpha' + q) E^T: its inverse comes with it
            alpha, vecs = adapted_eigen(Pg_kk, self.cfg.alpha_min, self.cfg.alpha_max)
            alpha = alpha + self._qg_scalar
            Pg_pred = (vecs * alpha) @ vecs.T
            Pg_pred_inv = (vecs / alpha) @ vecs.T
        else:
            if self.cfg.adaptive:
                Pg_pred = adapt_covariance(Pg_kk, self.cfg.alpha_min, self.cfg.alpha_max) + self.Qg
            else:
                Pg_pred = Pg_kk + self.Qg
            Pg_pred_inv = np.linalg.inv(Pg_pred)
        # coupling, eq. 24-25
        W = A @ self.V + E
        WPg = W @ Pg_kk
        V_pred = WPg @ Pg_pred_inv
        # fault-free state filter prediction, eq. 19-20
        WmV = W - V_pred
        x_pred = A @ self.x_bar + self.B @ u + f + WmV @ self.gamma
        # eq. 20: W P W^T - V P_pred V^T = (W - V) (W P)^T, since V P_pred = W P (eq. 25)
        Px_pred = A @ self.Px @ A.T + Q + WmV @ WPg.T
        return Pg_pred, V_pred, x_pred, Px_pred

    def _reference_step(self, u, y_next, E, A, Q, f, sel, learn=True) -> None:
        """The numpy reference of :meth:`step` (any C, any Q^gamma)."""
        C = self.C
        Pg_pred, V_pred, x_pred, Px_pred = self._prediction(u, E, A, Q, f)
        H = V_pred[sel] if sel is not None else C @ V_pred                 # eq. 26
        # fault-free state filter correction, eq. 21-23
        CP = Px_pred[sel] if sel is not None else C @ Px_pred              # C P (m x n)
        S_bar = (CP[:, sel] if sel is not None else CP @ C.T) + self.R
        S_bar_inv = np.linalg.inv(S_bar)
        K_x = CP.T @ S_bar_inv                                              # eq. 21
        r = y_next - (x_pred[sel] if sel is not None else C @ x_pred)
        self.x_bar = x_pred + K_x @ r                                       # eq. 22
        Px = Px_pred - K_x @ CP                                             # eq. 23
        self.Px = 0.5 * (Px + Px.T)     # keep it symmetric: rounding would break eq. 15's eigh
        # fault filter correction, eq. 16-18
        if learn:
            HPg = H @ Pg_pred
            S = HPg @ H.T + S_bar
            K_g = np.linalg.solve(S, HPg).T                                 # eq. 16
            self.gamma = self.gamma + K_g @ (r - H @ self.gamma)            # eq. 17
            Pg = Pg_pred - K_g @ HPg                                        # eq. 18
            if self.bounded:
                self.gamma = project_box(self.gamma, 0.5 * (Pg + Pg.T))
        else:
            S, K_g, Pg = S_bar, np.zeros((self.p, len(r))), Pg_pred
        self.Pg = 0.5 * (Pg + Pg.T)
        self.V = V_pred - K_x @ H                                           # eq. 27
        self.r, self.S, self.K_x, self.K_gamma = r, S, K_x, K_g
