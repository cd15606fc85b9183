"""One SCA step of the trajectory sub-problem (paper, problem (20)), written in Clarabel's conic form.

For a fixed (relaxed) schedule alpha and a linearisation point q^t, the step solves

    max  R - lambda * sum_n (P0 phi[n] + Pi S[n] + psi[n])                (Dinkelbach, fixed lambda)
    s.t. R <= sum_n R_k^lb[n]                                   for all k
         1 + mu[n]^2 <= L^t^2 + 2 L^t (L - L^t)                 (19a)
         L^2 <= M (M - |v^t|^2/v0^2 + 2 v^t.v / v0^2)            (19b)
         L^2 <= S^t^2/M^t + 2 S^t (S - S^t)/M^t - (S^t/M^t)^2 (M - M^t)   (19c)
         |v[n]| <= Vmax,  (|a[n]| <= a_max),  q[0] = q[N] = start

with mu = |a|/g + rho S_FP |v|^2 / (2 W) (the kappa upper bound with a.v = |a||v|).
For Zeng's PECM (kappa = 1), (19a) becomes L = 1.

The power is charged over the N + 1 slots n = -1..N-1 of `planner.power.charged_kinematics`:
the mission leaves a hover over q[0] and stops at q[N] (q[-1] = q[0], q[N+1] = q[N]), so the
acceleration from rest, a[-1] = v[0]/dt, is paid for (and limited by a_max) like the final
stop; the hover power of slot -1 belongs to the take-off and is taken off the energy as a
constant (`planner.power.slot_power`). The problem's positions are x[0..N+1] = q[-1..N], with
x[0] = x[1] = x[N+1] = start.

What differs from the paper's statement, and why:
- The slack G_k[n] >= H^2 + |q[n] - g_k|^2 is substituted, not kept free: the rate bound
  decreases in G, so G is tight at the optimum, and a free G lets the solver stall in slots
  where alpha_k[n] = 0 (G is then unconstrained). The substituted bound is concave quadratic in
  q, so each user's rate constraint is one second-order cone.
- The paper's rate bound prints (G + gamma0) G^t in the denominator of its Taylor term; the
  first-order expansion of log2(1 + gamma0/G) at G^t has (G^t + gamma0) G^t, used here.
- Slack variables are kept only where a cone needs them: A >= |a|/g, B >= |v|^2/Vmax^2 (which
  also carries the speed limit as the linear B <= 1 and the blade term), L, M, S, and
  Psi >= B^(3/2) for the parasite power (two rotated cones, see below). phi and psi of the paper are
  these expressions, not separate slacks.
- Everything is scaled: positions in units of Vmax*dt (so a slot's step is at most 1), power in
  units of the hover power P0 + Pi, rates in units of the current worst user's rate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from planner.channel import spectral_efficiency
from planner.errors import SolverError
from planner.params import Scenario
from planner.power import charged_kinematics, slot_power

#: The speed constraint is tightened by this fraction so solver round-off never exceeds Vmax.
SPEED_MARGIN = 1e-7
_ALPHA_MIN = 1e-9  # schedule weights below this are treated as zero


@dataclass
class LinearisationPoint:
    """The SCA expansion point: the previous trajectory and the tight slack values there."""

    u: np.ndarray  # (N, 2) scaled velocity v / Vmax
    L: np.ndarray  # kappa bound (1 for Zeng)
    M: np.ndarray  # induced-velocity ratio sqrt(L^2 + b^2) - b
    S: np.ndarray  # L sqrt(M)


@dataclass
class StepResult:
    positions_m: np.ndarray  # new q[0..N], m
    objective: float  # Dinkelbach objective R - lambda E at the optimum (scaled): >= 0 up to tolerance
    rate: float  # R at the optimum, in units of rate_scale
    energy: float  # surrogate energy at the optimum, in hover-power slots
    solve_seconds: float  # time inside Clarabel: solver set-up (or data update) and solve
    iterations: int
    status: str


class TrajectoryProblem:
    """The SCA trajectory sub-problem of one scenario and model, assembled with scipy.sparse.

    The sparsity pattern of everything but the rate cones is fixed for a scenario; the values
    that change with the linearisation point are written into stored index arrays.
    """

    def __init__(self, scenario: Scenario, model: str = "gpecm", settings: clarabel.DefaultSettings | None = None):
        if model not in ("gpecm", "zeng"):
            raise ValueError(f"model: expected 'gpecm' or 'zeng', got {model!r}")
        self.scenario, self.model = scenario, model
        self.settings = settings
        af = scenario.airframe
        self.N = scenario.n_slots
        self.Ns = n = self.N + 1  # charged slots -1..N-1 (see the module docstring)
        self.dt = scenario.slot_s
        self.vs = scenario.max_speed_mps  # speed scale
        self.lq = self.vs * self.dt  # position scale
        self.ph = af.hover_power_w  # power scale
        self.ca = self.vs / (self.dt * af.gravity_mps2)  # |a|/g per unit of scaled second difference
        self.cd = af.air_density_kgpm3 * af.flat_plate_area_m2 * self.vs ** 2 / (2.0 * af.weight_n)
        self.r = self.vs ** 2 / af.hover_induced_velocity_mps ** 2
        # Objective weights of B (blade), S (induced) and Psi (parasite), in hover-power units.
        self.w_blade = af.blade_power_w * 3.0 * self.vs ** 2 / af.tip_speed_mps ** 2 / self.ph
        self.w_ind = af.induced_power_w / self.ph
        self.w_par = af.parasite_coefficient * self.vs ** 3 / self.ph
        # Slot -1's hover (P0 + Pi, one unit) belongs to the take-off: only its excess is charged.
        self.const_power = n * af.blade_power_w / self.ph - 1.0
        # Variable layout: x[0..N+1] = q[-1..N] (2 each), then A, B, L, M, S, Psi, W (Ns each), then R.
        self.ix = lambda k, c: 2 * k + c
        base = 2 * (n + 1)
        self.iA, self.iB, self.iL, self.iM, self.iS, self.iP, self.iW = (base + j * n + np.arange(n) for j in range(7))
        self.iR = base + 7 * n
        self.nv = self.iR + 1
        self._build_fixed()
        self._solver, self._solver_key = None, None

    # --- assembly helpers -------------------------------------------------------------------
    def _build_fixed(self) -> None:
        """The rows whose pattern never changes; value slots that change are recorded."""
        # Here N counts the charged slots (self.Ns) and x[N] is the last position, q[N].
        n, N = np.arange(self.Ns), self.Ns
        sc = self.scenario
        start = sc.start / self.lq
        rows, cols, vals, b = [], [], [], []
        self._row = 0

        def block(r, c, v, bb):
            rows.append(np.asarray(r) + self._row)
            cols.append(np.asarray(c))
            vals.append(np.asarray(v, dtype=float))
            off = self._row
            self._row += len(bb)
            b.append(np.asarray(bb, dtype=float))
            return off

        cones = []
        # Equalities: x[0] = x[1] = x[N] = start, i.e. q[-1] = q[0] = q[N] = start (s = b - A x = 0).
        eq_c = [self.ix(j, c) for j in (0, 1, N) for c in (0, 1)]
        block(np.arange(6), eq_c, np.ones(6), np.tile(start, 3))
        cones.append(clarabel.ZeroConeT(6))
        # Linear inequalities (s = b - A x >= 0): B <= 1 - margin, A <= a_max/g, M >= 0, S >= 0.
        lin_r, lin_c, lin_v, lin_b = [n], [self.iB], [np.ones(N)], [np.full(N, (1 - SPEED_MARGIN) ** 2)]
        # A <= a_max/g; without a limit, A <= 2 ca + 1, which |v| <= Vmax already implies: it
        # keeps A bounded where nothing else prices it (Zeng's model has no kappa).
        a_cap = 2.0 * self.ca + 1.0 if sc.max_accel_mps2 is None else sc.max_accel_mps2 / sc.airframe.gravity_mps2
        lin_r.append(N + n)
        lin_c.append(self.iA)
        lin_v.append(np.ones(N))
        lin_b.append(np.full(N, a_cap))
        k = 2 * N
        block(np.concatenate(lin_r), np.concatenate(lin_c), np.concatenate(lin_v), np.concatenate(lin_b))
        cones.append(clarabel.NonnegativeConeT(k))

        # Scaled velocity u_n = x[n+1] - x[n]; second difference with x[N+1] = x[N] (q[N+1] = q[N]).
        def u_terms(c):  # (row-per-slot cols, vals) of u_n component c
            return (np.stack([self.ix(n + 1, c), self.ix(n, c)], 1), np.tile([1.0, -1.0], (N, 1)))

        def acc_terms(c):
            idx = np.stack([self.ix(np.minimum(n + 2, N), c), self.ix(n + 1, c), self.ix(n, c)], 1)
            return idx, np.tile([self.ca, -2.0 * self.ca, self.ca], (N, 1))

        # SOC3 per slot: (A, a_x/g, a_y/g): s = [A; acc] -> A x = -[A; acc].
        r3 = 3 * n
        ax_c, ax_v = acc_terms(0)
        ay_c, ay_v = acc_terms(1)
        r = np.concatenate([r3, np.repeat(r3 + 1, 3), np.repeat(r3 + 2, 3)])
        c = np.concatenate([self.iA, ax_c.ravel(), ay_c.ravel()])
        v = -np.concatenate([np.ones(N), ax_v.ravel(), ay_v.ravel()])
        block(r, c, v, np.zeros(3 * N))
        cones += [clarabel.SecondOrderConeT(3)] * N
        # The autopilot's limits, when the scenario names them (a / g as above).
        if sc.max_jerk_mps3 is not None:
            self._jerk_rows(block, cones, n, N, sc.max_jerk_mps3 * self.dt / sc.airframe.gravity_mps2)
        self._lat_off = None
        if sc.max_corner_accel_mps2 is not None and N > 3:
            self._lat_off = self._lateral_rows(block, cones, N, sc.max_corner_accel_mps2 / sc.airframe.gravity_mps2)
        # SOC4 per slot: |u|^2 <= B: s = [B + 1; B - 1; 2 u_x; 2 u_y].
        r4 = 4 * n
        ux_c, ux_v = u_terms(0)
        uy_c, uy_v = u_terms(1)
        r = np.concatenate([r4, r4 + 1, np.repeat(r4 + 2, 2), np.repeat(r4 + 3, 2)])
        c = np.concatenate([self.iB, self.iB, ux_c.ravel(), uy_c.ravel()])
        v = -np.concatenate([np.ones(N), np.ones(N), 2 * ux_v.ravel(), 2 * uy_v.ravel()])
        block(r, c, v, np.stack([np.ones(N), -np.ones(N), np.zeros(N), np.zeros(N)], 1).ravel())
        cones += [clarabel.SecondOrderConeT(4)] * N
        # (19a) as SOC4 per slot: 1 + mu^2 <= Y, Y = 2 L^t L - L^t^2:
        #   s = [Y + 1; Y - 1; 2; 2 mu], mu = A + cd B.  Zeng: L = 1 (kept as an equality later).
        if self.model == "gpecm":
            r = np.concatenate([r4, r4 + 1, r4 + 3, r4 + 3])
            c = np.concatenate([self.iL, self.iL, self.iA, self.iB])
            v = -np.concatenate([np.ones(N), np.ones(N), 2 * np.ones(N), 2 * self.cd * np.ones(N)])
            off = block(r, c, v, np.zeros(4 * N))
            self._t_rows = off + r4  # value slots depending on L^t: coefficients of L and constants
            cones += [clarabel.SecondOrderConeT(4)] * N
        # (19b) as SOC3 per slot: L^2 <= M (M + lin), lin = r (2 u^t.u - |u^t|^2):
        #   s = [2M + lin; -lin; 2L].  The u coefficients depend on u^t.
        r = np.concatenate([r3, r3 + 2, np.repeat(r3, 4), np.repeat(r3 + 1, 4)])
        cu = np.concatenate([ux_c, uy_c], 1)  # (N, 4) columns of u_x (2) and u_y (2)
        c = np.concatenate([self.iM, self.iL, cu.ravel(), cu.ravel()])
        v = -np.concatenate([2 * np.ones(N), 2 * np.ones(N), np.zeros(4 * N), np.zeros(4 * N)])
        off = block(r, c, v, np.zeros(3 * N))
        self._m_off = off
        cones += [clarabel.SecondOrderConeT(3)] * N
        # (19c) as SOC3 per slot: L^2 <= Z, Z = c0 + cS S + cM M: s = [Z + 1; Z - 1; 2L].
        r = np.concatenate([r3, r3, r3 + 1, r3 + 1, r3 + 2])
        c = np.concatenate([self.iS, self.iM, self.iS, self.iM, self.iL])
        v = -np.concatenate([np.zeros(4 * N), 2 * np.ones(N)])
        off = block(r, c, v, np.zeros(3 * N))
        self._s_off = off
        cones += [clarabel.SecondOrderConeT(3)] * N
        # Parasite: Psi >= B^(3/2) as two rotated cones through W: B^2 <= W Psi and W^2 <= B.
        # (A power cone says it in one, but a single non-symmetric cone makes Clarabel leave
        # its symmetric-cone steps for every iteration: slower, and more iterations.)
        #   s = [W + Psi; W - Psi; 2B]  and  s = [B + 1; B - 1; 2W].
        r = np.concatenate([r3, r3, r3 + 1, r3 + 1, r3 + 2])
        c = np.concatenate([self.iW, self.iP, self.iW, self.iP, self.iB])
        v = -np.concatenate([np.ones(N), np.ones(N), np.ones(N), -np.ones(N), 2 * np.ones(N)])
        block(r, c, v, np.zeros(3 * N))
        cones += [clarabel.SecondOrderConeT(3)] * N
        r = np.concatenate([r3, r3 + 1, r3 + 2])
        c = np.concatenate([self.iB, self.iB, self.iW])
        v = -np.concatenate([np.ones(N), np.ones(N), 2 * np.ones(N)])
        block(r, c, v, np.tile([1.0, -1.0, 0.0], N))
        cones += [clarabel.SecondOrderConeT(3)] * N
        if self.model == "zeng":
            block(n, self.iL, np.ones(N), np.ones(N))
            cones.append(clarabel.ZeroConeT(N))
        self._rows = np.concatenate(rows)
        self._cols = np.concatenate(cols)
        self._vals = np.concatenate(vals)
        self._b = np.concatenate(b)
        self._cones = cones
        self._nrows = self._row
        # Objective: minimise -R + lam * (const + w_blade B + w_ind S + w_par Psi).
        self._cobj = np.zeros(self.nv)
        self._cobj[self.iB] = self.w_blade
        self._cobj[self.iS] = self.w_ind
        self._cobj[self.iP] = self.w_par

    def _acc_matrix(self, N: int) -> sp.csr_matrix:
        """a / g of the charged slots p = 0..N-1 as a matrix over the N + 1 positions (q[N+1] = q[N])."""
        p = np.arange(N)
        rows = np.repeat(p, 3)
        cols = np.stack([np.minimum(p + 2, N), p + 1, p], 1).ravel()
        vals = np.tile([self.ca, -2.0 * self.ca, self.ca], N)
        return sp.csr_matrix((vals, (rows, cols)), shape=(N, N + 1))  # duplicates (the last slot) summed

    def _jerk_rows(self, block, cones, n, N, cap: float) -> None:
        """|a[p] - a[p-1]| <= cap (a / g per slot) for p = -1..N-1 and the rest after: from the hover's
        zero acceleration before the start to zero after the final stop. SOC3 per row."""
        acc = self._acc_matrix(N)
        zero = sp.csr_matrix((1, N + 1))
        jerk = (sp.vstack([acc, zero]) - sp.vstack([zero, acc])).tocoo()  # (N + 1) rows
        jerk.sum_duplicates()
        keep = jerk.data != 0
        jr, jc, jv = jerk.row[keep], jerk.col[keep], jerk.data[keep]
        m = N + 1
        r = np.concatenate([3 * jr + 1, 3 * jr + 2])
        c = np.concatenate([self.ix(jc, 0), self.ix(jc, 1)])
        v = -np.concatenate([jv, jv])
        block(r, c, v, np.tile([cap, 0.0, 0.0], m))
        cones += [clarabel.SecondOrderConeT(3)] * m

    def _lateral_rows(self, block, cones, N, cap: float) -> int:
        """-cap <= n^t . a <= cap for the slots p = 1..N-2 (not the start from the hover nor the final
        stop), n^t the unit normal to the slot's velocity at the linearisation point: the acceleration
        across the track in turns, linearised. Two rows per slot; the coefficients are set per step."""
        p = np.arange(1, N - 1)
        cols = []
        for c in (0, 1):
            cols.append(np.stack([self.ix(p + 2, c), self.ix(p + 1, c), self.ix(p, c)], 1))
        cidx = np.concatenate(cols, 1)  # (len(p), 6)
        k = len(p)
        r = np.concatenate([np.repeat(2 * np.arange(k), 6), np.repeat(2 * np.arange(k) + 1, 6)])
        c = np.concatenate([cidx.ravel(), cidx.ravel()])
        off = block(r, c, np.full(len(r), 0.0), np.full(2 * k, cap))
        cones.append(clarabel.NonnegativeConeT(2 * k))
        self._lat_cols = cidx
        self._lat_slots = p
        return off

    # --- linearisation --------------------------------------------------------------------
    # --- linearisation --------------------------------------------------------------------
    def linearisation(self, positions_m: np.ndarray) -> LinearisationPoint:
        """Tight slack values at trajectory q^t (the SCA constraints hold with equality there), slots -1..N-1."""
        af = self.scenario.airframe
        v, a = charged_kinematics(positions_m, self.dt)
        u = v / self.vs
        if self.model == "gpecm":
            mu = np.linalg.norm(a, axis=1) / af.gravity_mps2 + self.cd * np.sum(u ** 2, axis=1)
            L = np.sqrt(1.0 + mu ** 2)
        else:
            L = np.ones(self.Ns)
        bb = 0.5 * self.r * np.sum(u ** 2, axis=1)
        M = L ** 2 / (np.hypot(L, bb) + bb)  # = sqrt(L^2 + b^2) - b without cancellation
        return LinearisationPoint(u, L, M, L * np.sqrt(M))

    def surrogate_power_w(self, positions_m: np.ndarray) -> np.ndarray:
        """Power the SCA objective charges at its own linearisation point, per slot 0..N-1 (the start in
        slot 0, as `planner.power.slot_power`): kappa-bound power (Zeng: kappa = 1)."""
        model = "gpecm_bound" if self.model == "gpecm" else "zeng"
        return slot_power(self.scenario.airframe, positions_m, self.dt, model).total_w

    # --- one step -------------------------------------------------------------------------
    def step(self, positions_m: np.ndarray, alpha: np.ndarray, lam: float, rate_scale: float) -> StepResult:
        """Solve the convexified sub-problem around q^t = positions_m for Dinkelbach weight `lam`.

        alpha: (N, K) schedule weights in [0, 1]. lam: EE weight in scaled units (rate per
        hover-power slot). rate_scale: the unit of R in bit/s/Hz.
        """
        N, sc = self.N, self.scenario
        lp = self.linearisation(positions_m)
        vals, b = self._vals.copy(), self._b.copy()
        n = np.arange(self.Ns)
        if self.model == "gpecm":
            # rows t+0, t+1 carry -2 L^t * L; constant -L^t^2 goes to b (s = b - A x).
            t0 = self._t_rows
            lt = lp.L
            self._set_rows(vals, t0, self.iL, -2.0 * lt)
            self._set_rows(vals, t0 + 1, self.iL, -2.0 * lt)
            b[t0] = -lt ** 2 + 1.0
            b[t0 + 1] = -lt ** 2 - 1.0
            b[t0 + 2] = 2.0
        # (19b): lin = r (2 u^t.u - |u^t|^2): row0 += lin, row1 -= lin.
        m0 = self._m_off + 3 * n
        ut = lp.u
        cx = 2.0 * self.r * ut[:, 0]
        cy = 2.0 * self.r * ut[:, 1]
        self._set_u_rows(vals, m0, cx, cy, sign=-1.0)
        self._set_u_rows(vals, m0 + 1, cx, cy, sign=+1.0)
        c_lin = -self.r * np.sum(ut ** 2, axis=1)
        b[m0] = c_lin
        b[m0 + 1] = -c_lin
        # (19c): Z = c0 + cS S + cM M with c0 = St^2/Mt - 2 St^2/Mt + (St/Mt)^2 Mt = 0 (tight form).
        st, mt = lp.S, lp.M
        cS = 2.0 * st / mt
        cM = -(st / mt) ** 2
        c0 = st ** 2 / mt - 2.0 * st ** 2 / mt + (st / mt) ** 2 * mt
        s0 = self._s_off + 3 * n
        self._set_rows(vals, s0, self.iS, -cS)
        self._set_rows(vals, s0, self.iM, -cM)
        self._set_rows(vals, s0 + 1, self.iS, -cS)
        self._set_rows(vals, s0 + 1, self.iM, -cM)
        b[s0] = c0 + 1.0
        b[s0 + 1] = c0 - 1.0
        if self._lat_off is not None:
            # n^t . acc <= cap and -n^t . acc <= cap; s = b - A x, so A holds +/- n^t . acc's coefficients.
            ut = lp.u[self._lat_slots]
            speed = np.linalg.norm(ut, axis=1)
            nrm = np.where(speed[:, None] > 1e-6, np.stack([-ut[:, 1], ut[:, 0]], 1) / np.maximum(speed, 1e-12)[:, None], 0.0)
            coef = np.array([self.ca, -2.0 * self.ca, self.ca])
            k = len(self._lat_slots)
            row = self._lat_off + 2 * np.arange(k)
            for c in (0, 1):
                for j in range(3):
                    col = self._lat_cols[:, 3 * c + j]
                    self._set_rows(vals, row, col, nrm[:, c] * coef[j])
                    self._set_rows(vals, row + 1, col, -nrm[:, c] * coef[j])
        # Rate cones, one per user: sum_n w |x_n - g_k|^2 <= const_k - R.
        rr, rc, rv, rb, rate_cones, key = self._rate_cones(positions_m, alpha, rate_scale)
        A = sp.csc_matrix((np.concatenate([vals, rv]),
                           (np.concatenate([self._rows, rr + self._nrows]), np.concatenate([self._cols, rc]))),
                          shape=(self._nrows + len(rb), self.nv))
        bvec = np.concatenate([b, rb])
        c = lam * self._cobj
        c[self.iR] = -1.0
        t0 = time.perf_counter()
        sol = self._solve(c, A, bvec, rate_cones, key)
        inside = time.perf_counter() - t0  # set-up or update, and the solve: all of it Clarabel's
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            raise SolverError(f"trajectory SCA step: Clarabel status {status} (N={N}, model={self.model})")
        x = np.asarray(sol.x)
        q = x[2: 2 * (N + 2)].reshape(N + 1, 2) * self.lq  # x[1..N+1] = q[0..N]
        q[0] = q[N] = sc.start  # the equality rows hold to solver precision; make them exact
        rate = float(x[self.iR])
        energy = self.const_power + float(self._cobj @ x)
        return StepResult(q, rate - lam * energy, rate, energy, inside, int(sol.iterations), status)

    def _solve(self, c, A, b, rate_cones, key):
        """Solve, reusing the previous Clarabel solver when the sparsity pattern is the same.

        The pattern changes only with the set of scheduled slots of each user (`key`); when it
        is unchanged, the data are updated in place and Clarabel keeps its symbolic
        factorisation and set-up (about a sixth of a solve at N = 150).
        """
        settings = self.settings or _default_settings()
        if self._solver is not None and key == self._solver_key and self._solver.is_data_update_allowed():
            self._solver.update(q=c, A=A.data, b=b)
        else:
            self._solver = clarabel.DefaultSolver(sp.csc_matrix((self.nv, self.nv)), c, A, b,
                                                  self._cones + rate_cones, settings)
            self._solver_key = key
        return self._solver.solve()

    def _set_rows(self, vals: np.ndarray, rows: np.ndarray, cols: np.ndarray, new: np.ndarray) -> None:
        """Overwrite the fixed-pattern entries at (rows[i], cols[i]) with new[i]."""
        key = self._key_index()
        pos = key[(rows.astype(np.int64) * self.nv + cols.astype(np.int64))]
        vals[pos] = new

    def _key_index(self):
        if not hasattr(self, "_key"):
            keys = self._rows.astype(np.int64) * self.nv + self._cols.astype(np.int64)
            self._key = _KeyMap(keys)
        return self._key

    def _set_u_rows(self, vals, rows, cx, cy, sign):
        """Entries of u_x and u_y (x[n+1] - x[n]) in `rows`, scaled by cx, cy and sign."""
        n = np.arange(self.Ns)
        for comp, coef in ((0, cx), (1, cy)):
            self._set_rows(vals, rows, self.ix(n + 1, comp), sign * coef)
            self._set_rows(vals, rows, self.ix(n, comp), -sign * coef)

    def _rate_cones(self, positions_m, alpha, rate_scale):
        sc = self.scenario
        g0 = sc.channel.reference_snr
        h2 = sc.altitude_m ** 2
        q = np.asarray(positions_m)[: self.N]
        users = sc.users
        d2 = h2 + np.sum((q[:, None, :] - users[None]) ** 2, axis=-1)  # G^t, (N, K)
        se = np.log2(1.0 + g0 / d2)
        slope = g0 / (np.log(2.0) * d2 * (d2 + g0))  # -d/dG log2(1 + g0/G) at G^t
        al = np.asarray(alpha, dtype=float)
        rows, cols, vals, bs, cones, supports = [], [], [], [], [], []
        row = 0
        for k in range(users.shape[0]):
            wts = al[:, k] * slope[:, k] * self.lq ** 2 / rate_scale
            const = np.sum(al[:, k] * (se[:, k] + slope[:, k] * (d2[:, k] - h2))) / rate_scale
            # Slot 0 communicates from the fixed start point: its term is a constant.
            sel = np.nonzero(al[1:, k] > _ALPHA_MIN)[0] + 1
            supports.append(sel)
            g = users[k] / self.lq
            fixed = wts[0] * np.sum((sc.start / self.lq - g) ** 2)
            ck = const - fixed
            m = len(sel)
            # s = [ck - R + 1; ck - R - 1; 2 sqrt(w)(x - g) ...] ; A = -(coefficients).
            sw = 2.0 * np.sqrt(wts[sel])
            r_idx = np.concatenate([[0, 1], 2 + 2 * np.arange(m), 3 + 2 * np.arange(m)]) + row
            c_idx = np.concatenate([[self.iR, self.iR], self.ix(sel + 1, 0), self.ix(sel + 1, 1)])  # q[n] is x[n+1]
            v_idx = np.concatenate([[1.0, 1.0], -sw, -sw])
            b_idx = np.concatenate([[ck + 1.0, ck - 1.0], -sw * g[0], -sw * g[1]])
            b_full = np.zeros(2 + 2 * m)
            b_full[:2] = b_idx[:2]
            b_full[2::2] = b_idx[2:2 + m]
            b_full[3::2] = b_idx[2 + m:]
            rows.append(r_idx)
            cols.append(c_idx)
            vals.append(v_idx)
            bs.append(b_full)
            cones.append(clarabel.SecondOrderConeT(2 + 2 * m))
            row += 2 + 2 * m
        key = tuple(s.tobytes() for s in supports)
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), np.concatenate(bs), cones, key


class _KeyMap:
    """Position of each (row, col) key in the fixed triplet arrays (keys are unique there)."""

    def __init__(self, keys: np.ndarray):
        self.order = np.argsort(keys, kind="stable")
        self.sorted = keys[self.order]

    def __getitem__(self, wanted: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(self.sorted, wanted)
        if np.any(pos >= len(self.sorted)) or np.any(self.sorted[np.minimum(pos, len(self.sorted) - 1)] != wanted):
            raise KeyError("entry outside the fixed sparsity pattern")
        return self.order[pos]


def _default_settings() -> clarabel.DefaultSettings:
    from planner.scheduling import solver_settings

    return solver_settings()


def rates_at(scenario: Scenario, positions_m: np.ndarray) -> np.ndarray:
    """log2(1 + SNR) of each user in each slot n (from q[n]), shape (N, K)."""
    return spectral_efficiency(scenario, np.asarray(positions_m)[: scenario.n_slots])
