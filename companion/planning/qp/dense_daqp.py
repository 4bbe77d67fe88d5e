"""Dense backend of the SCA subproblem: the states eliminated (condensed), a QP in the jerks, by DAQP.

The motion model is linear in the jerk inputs and the start state (eqs. 12-23):
per axis P = T_p J + B_p, V = T_v J + B_v, A = T_a J + B_a, with the lower
triangular T matrices of :mod:`~companion.planning.dynamics`. Substituting them
into the subproblem of :mod:`companion.planning.sca` leaves a dense QP in the
3N jerks (and the slacks)

    minimise ½ xᵀ H x + fᵀ x   s.t.  end state (26h),  lower <= A x <= upper,

whose Hessian is block diagonal: one N x N block, the same for the three axes,
from (24)/(25) and the proximal term. The rows are the end state (equalities),
the polytope rows (26d)/(26e), v_z/a_z, the heights (26f) and the obstacle /
rate / data rows of the linearisation (:mod:`~companion.planning.qp.dense_rows`)
— only rows that can bind: obstacle rows switched off by λ (big-M) or pruned,
and rate rows off κ, are left out, and so are the rows of slot N, which the end
state fixes (they bound its slack).

Solved with DAQP, a dual active-set method, on y = R x (H = RᵀR, so DAQP
sees the identity Hessian; the rows T R⁻¹ are formed with BLAS). Two things
keep the work proportional to the rows that bind rather than to the ~16 N rows
there are:

- *rows on demand*: each row is a 3-vector on one state (p, v or a) of one
  slot, so all of them are evaluated on a candidate solution in O(rows); the
  QP is solved on a working set (equalities, data rows, the rows active at the
  last solution) and the violated rows are added until none is — then the
  solution is that of the full QP (the rows left out have zero multipliers);
- *warm start*: the active set of the last solve is kept per row identity
  (kind, slot, index) and, shifted by the elapsed slots in a receding horizon,
  starts the next solve, so a replan or a later SCA iteration needs a few
  active-set iterations.

The slacks are exact penalties, so the QP is first solved *without* them; that
solution is the penalised subproblem's own whenever the multipliers stay below
the penalties (the KKT conditions of the penalised QP then hold with zero
slacks), which is checked. Otherwise the QP with the slacks is solved; they get
a tiny quadratic weight there (an active-set method needs a positive definite
Hessian), and the objective reported is the subproblem's own.

Cold starts (no kept active set) are where an active-set method is weakest: the
hard QP is skipped when the reference already misses the data rows and capped
at COLD_HARD_ITER_LIMIT iterations otherwise, and with ``cold_soft_limit`` set
a large cold start that needs the slacks is handed back to the caller (the
sparse interior-point model of :mod:`~companion.planning.qp.fallback` solves it
and :meth:`DenseDaqpSolver.seed` keeps the active set of that solution). The
condensed Hessian's conditioning grows like N⁶, so the pool
(:mod:`~companion.planning.qp.pool`) uses this form only up to a few hundred slots.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from companion.planning.dynamics import motion_matrices, motion_offsets
from companion.planning.qp.dense_rows import (
    BIG,
    DATA,
    EQ,
    OBS_XY,
    OBS_Z,
    RATE,
    Catalogue,
    RowList,
    catalogue,
    limits_key,
    member,
    row_code,
    shift_codes,
    slack_codes,
    static_rows,
)
from companion.planning.qp.protocol import QpSolution, QpStatus
from companion.planning.sca import Linearization, ScaProblem, effort
from uavdc.errors import SolverFailed

__all__ = ["DenseDaqpSolver"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
# Quadratic weight of a slack relative to the smallest pivot of the jerk block: the penalised
# solution moves by ~weight/penalty (negligible), and the Hessian is positive definite.
SLACK_WEIGHT = 1.0
DAQP_OK = (1, 2)  # optimal, soft-optimal
DAQP_INFEASIBLE = -1
DAQP_ITER_LIMIT = -4
DAQP_EQUALITY = 5
DAQP_ACTIVE = 1  # sense bits: active (at the upper bound), | 2 for the lower bound
DAQP_LOWER = 2
SLACK_ZERO = 1e-7  # a slack above this was needed
VIOLATION_TOL = 1e-6  # a row outside the working set violated by more (relative) joins it
# DAQP iterations of the hard QP from a cold start before the QP with the slacks is solved instead
# (the same solution when the hard one is feasible): cold hard QPs that were feasible took 13-40
# iterations on the paper missions, proving one infeasible several hundred.
COLD_HARD_ITER_LIMIT = 150
MAX_ROUNDS = 30  # working-set rounds before the full row set is used


# OpenBLAS runs products this small on one thread anyway (measured up to 60 x 60): no limiter needed.
SMALL_BLAS_N = 60
_BLAS: list[Any] = []  # threadpoolctl controller, made on first use (not at import)


def _one_blas_thread() -> Any:
    """Context: BLAS on one thread. The matrices are small (N <= a few hundred); on a busy 2-core
    machine OpenBLAS's threads turned a 0.06 ms 116 x 116 product into ~20 ms."""
    from threadpoolctl import ThreadpoolController

    if not _BLAS:
        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


@dataclass(frozen=True, slots=True)
class _Condensed:
    """The subproblem condensed to the jerks and scaled to y = R x (see the module docstring)."""

    off: FloatArray  # (3, N, 3) B_p, B_v, B_a (19), (21), (23): the states' part from the start state
    mats: FloatArray  # (3, N, N) T_q R⁻¹: the states' part from y
    r_inv: FloatArray  # (N, N) R⁻¹ of the jerk block H = RᵀR
    f_jerk: FloatArray  # (3N,) R⁻ᵀ f, axis-major
    pivot: float  # smallest diagonal entry of H (scales the slacks' quadratic weight)

    def jerks(self, y: FloatArray) -> FloatArray:
        """The jerks (N, 3) of the jerk part of y."""
        n = self.r_inv.shape[0]
        return np.asarray(self.r_inv @ y.reshape(3, n).T)


@dataclass(frozen=True, slots=True)
class _Slacks:
    """The slack variables of the soft QP: which slacks (full numbering s_1..s_N, σ_k, s_k) and their bounds."""

    of: IntArray  # the slacks that are variables, in column order
    col_of: IntArray  # (N + 2K,) column of each slack, -1 if it is not a variable
    lower: FloatArray  # bounds of the scaled variables r_s · slack
    upper: FloatArray
    codes: IntArray  # identities of those bounds (warm starts)
    r_s: float


@dataclass(frozen=True, slots=True)
class _RoundQp:
    """DAQP's rows of one working-set round: lower <= a y <= upper, warm-start senses, row identities."""

    a: FloatArray
    lower: FloatArray
    upper: FloatArray
    sense: NDArray[np.int32]
    codes: IntArray


class DenseDaqpSolver:
    """The subproblem of :class:`~companion.planning.sca.Linearization` as a dense QP in the jerks.

    One instance serves one horizon N (``compatible``). The active set of the
    last solve is kept; ``align(t_s)`` / ``shift(k)`` move it to a later start
    for the next receding-horizon step and the next solve starts from it
    (``forget`` drops it).
    """

    def __init__(self, problem: ScaProblem) -> None:
        self.n_slots = problem.n_slots
        self.n_sensors = problem.n_sensors
        self.n_obstacles = problem.n_obstacles
        self.n_facet_pairs = int(problem.facet_normals.shape[0])
        self.slot_s = problem.slot_s
        mm = motion_matrices(problem.n_slots, problem.slot_s)
        self.T = np.stack([mm.T_p, mm.T_v, mm.T_a])  # (3, N, N): p, v, a
        with contextlib.nullcontext() if self.n_slots <= SMALL_BLAS_N else _one_blas_thread():
            self._TvTv = mm.T_v.T @ mm.T_v
            self._TaTa = mm.T_a.T @ mm.T_a
        self._static: tuple[tuple[float, ...], RowList] | None = None  # rows fixed by the limits
        self._eye: FloatArray = np.eye(0)  # DAQP's Hessian (the identity in y)
        self._active = np.zeros(0, dtype=np.int64)  # codes of the rows active at the last solution
        self._active_upper = np.zeros(0, dtype=np.int64)  # ... of those, at their upper bound
        self.t_s: float | None = None  # start time of the last solve (see ``align``)
        self.last_iterations = 0  # DAQP iterations of the last solve (all rounds)
        self.last_rounds = 0  # working-set rounds of the last solve
        self.last_rows = 0  # rows in the last working set
        self.last_slack_vars = 0  # slack variables of the last soft solve (the used ones only)
        self.last_infeasible = False
        self.last_gave_up = False  # the last solve was a large cold start left to the caller
        # Give a cold start that needs the slacks back (SolverFailed, ``last_gave_up``) when
        # variables x catalogue rows exceed this; None: always solve it.
        self.cold_soft_limit: int | None = None
        self.last_soft = False  # the last solve was the QP with the slacks
        self._slacks_needed = False  # ... and some slack was positive: start with it next time
        self._tried_rows: IntArray | None = None  # catalogue rows of this solve's hard attempt
        self._ref_states: FloatArray | None = None  # (3, N, 3) p, v, a of a cold start's reference

    def compatible(self, problem: ScaProblem) -> bool:
        return (
            problem.n_slots == self.n_slots
            and problem.n_sensors == self.n_sensors
            and problem.n_obstacles == self.n_obstacles
            and problem.facet_normals.shape[0] == self.n_facet_pairs
            and problem.slot_s == self.slot_s
        )

    @property
    def active_codes(self) -> IntArray:
        """Codes (:func:`~companion.planning.qp.dense_rows.row_code`) of the rows active at the last solution."""
        return self._active.copy()

    @property
    def has_active_set(self) -> bool:
        """An active set is kept from an earlier solve (the next one starts warm)."""
        return self._active.size != 0

    def forget(self) -> None:
        """Drop the kept active set (the next solve starts cold)."""
        self._slacks_needed = False
        self._active = np.zeros(0, dtype=np.int64)
        self._active_upper = np.zeros(0, dtype=np.int64)

    def shift(self, slots: int) -> None:
        """Move the kept active set ``slots`` slots earlier (a receding-horizon step)."""
        if slots == 0 or self._active.size == 0:
            return
        self._active = shift_codes(self._active, slots)
        self._active_upper = shift_codes(self._active_upper, slots)

    def seed(self, problem: ScaProblem, lin: Linearization, sol: QpSolution, rel_tol: float = 1e-5) -> None:
        """Keep the active set of another solver's solution of this subproblem (an interior point's)."""
        n, k_sn = self.n_slots, self.n_sensors
        cat = self._catalogue(problem, lin)
        slack = np.concatenate([sol.slack_obstacle[1:], sol.slack_rate, sol.slack_data])
        val = self._values(cat, np.stack([sol.p[1:], sol.v[1:], sol.a[1:]]), slack)
        scale = 1.0 + np.minimum(np.abs(cat.lower), np.abs(cat.upper))
        free = cat.kind != EQ
        at_lo = free & (np.abs(val - cat.lower) <= rel_tol * scale)
        at_up = free & (np.abs(val - cat.upper) <= rel_tol * scale) & ~at_lo
        data_val = np.einsum("kni,ni->k", cat.data_coef, sol.p[1:]) + slack[n + k_sn + cat.data_sn]
        data_at = np.abs(data_val - cat.data_lower) <= rel_tol * (1.0 + np.abs(cat.data_lower))
        self._slacks_needed = bool(np.any(slack > SLACK_ZERO))
        codes = cat.code
        active = [codes[at_lo | at_up], row_code(DATA, 0, cat.data_sn[data_at])]
        if self._slacks_needed:
            at_bound = np.abs(slack - cat.slack_lower) <= SLACK_ZERO
            active.append(slack_codes(np.arange(slack.size), n)[at_bound])
        self._active = np.concatenate(active)
        self._active_upper = codes[at_up]

    def inherit(self, other: DenseDaqpSolver) -> None:
        """Start from another horizon's kept active set (rows beyond this horizon never match)."""
        if other.slot_s == self.slot_s and other.n_sensors == self.n_sensors:
            self._active, self._active_upper = other._active.copy(), other._active_upper.copy()
            self._slacks_needed = other._slacks_needed
            self.t_s = other.t_s

    def align(self, t_s: float) -> None:
        """Shift the kept active set from the last solve's start time to ``t_s`` (whole slots)."""
        if self.t_s is not None:
            self.shift(round((t_s - self.t_s) / self.slot_s))
        self.t_s = t_s

    # -- solve ------------------------------------------------------------------------

    def solve(self, problem: ScaProblem, lin: Linearization) -> QpSolution:
        if not self.compatible(problem):
            raise ValueError("problem does not match the solver's horizon")
        if self.n_slots <= SMALL_BLAS_N:
            return self._solve(problem, lin)
        with _one_blas_thread():
            return self._solve(problem, lin)

    def _catalogue(self, problem: ScaProblem, lin: Linearization) -> Catalogue:
        """The rows of this subproblem (the static ones kept while the limits stay the same)."""
        key = limits_key(problem)
        if self._static is None or self._static[0] != key:
            self._static = (key, static_rows(problem))
        return catalogue(problem, lin, self._static[1])

    def _condense(self, problem: ScaProblem, lin: Linearization) -> _Condensed:
        """Eqs. (15)-(25) per axis: the objective in the jerks, its Cholesky factor and the rows' maps in y."""
        n = self.n_slots
        d = self.slot_s
        off = np.empty((3, n, 3))  # B_p, B_v, B_a (19), (21), (23) per axis
        for axis in range(3):
            b = motion_offsets(n, d, float(problem.p0[axis]), float(problem.v0[axis]), float(problem.a0[axis]))
            off[:, :, axis] = np.stack(b)
        s, w = problem.obj_scale, problem.weights
        tp = self.T[0]
        prox = lin.prox[1:]
        h_blk = 2.0 * (s * w[0] * self._TvTv + s * w[1] * self._TaTa + (tp.T * prox) @ tp)
        h_blk[np.diag_indices_from(h_blk)] += 2.0 * s * w[2]
        r_blk, info = sla.lapack.dpotrf(h_blk, lower=0)
        if info != 0:
            raise SolverFailed(f"condensed subproblem: Hessian not positive definite (dpotrf {info})")
        r_blk = np.triu(r_blk)
        r_inv, info = sla.lapack.dtrtri(r_blk, lower=0)  # (not solve_triangular: its threaded trsm is slow)
        if info != 0:
            raise SolverFailed(f"condensed subproblem: singular Cholesky factor (dtrtri {info})")
        g = 2.0 * (
            s * w[0] * (self.T[1].T @ off[1])
            + s * w[1] * (self.T[2].T @ off[2])
            + tp.T @ (prox[:, None] * (off[0] - lin.p_ref[1:]))
        )
        return _Condensed(
            off=off,
            mats=self.T @ r_inv,
            r_inv=r_inv,
            f_jerk=(r_inv.T @ g).T.reshape(-1),
            pivot=float(np.min(np.diag(h_blk))),
        )

    def _start(self, cat: Catalogue, lin: Linearization) -> None:
        """Prepare a cold start (no kept active set): the reference's states, and whether it needs the slacks."""
        self._tried_rows = None
        self._ref_states = None
        if self._active.size != 0:
            return
        d = self.slot_s
        pr = lin.p_ref
        v_ref = np.gradient(pr, d, axis=0)
        self._ref_states = np.stack([pr[1:], v_ref[1:], np.gradient(v_ref, d, axis=0)[1:]])
        if cat.data_sn.size:
            # A cold start whose reference misses the data rows (e.g. a path resampled to fewer
            # slots) needs the data slack: skip proving the hard QP infeasible (~40 % of the work).
            at_ref = np.einsum("kni,ni->k", cat.data_coef, lin.p_ref[1:])
            self._slacks_needed = bool(np.any(at_ref < cat.data_lower))

    def _solve(self, problem: ScaProblem, lin: Linearization) -> QpSolution:
        """The hard QP first (its solution is the penalised QP's while the multipliers stay below the
        penalties), unless slot N's rows need a slack or the last solve did (proving a hard QP
        infeasible costs an active-set method many iterations); then the QP with the slacks."""
        n, k_sn = self.n_slots, self.n_sensors
        qp = self._condense(problem, lin)
        cat = self._catalogue(problem, lin)
        cold = self._active.size == 0
        self._start(cat, lin)
        slot_n_ok = cat.slack_lower[n - 1] <= 0.0 and not np.any(cat.slack_lower[n : n + k_sn] > 0.0)
        y = None
        iters = 0
        if slot_n_ok and not self._slacks_needed:
            y = self._solve_hard(problem, cat, qp, COLD_HARD_ITER_LIMIT if cold else None)
            iters = self.last_iterations
        self.last_gave_up = False
        # (Not ``cold``: a hard attempt that DAQP solved has kept its active set.)
        if y is None and self._active.size == 0 and self.cold_soft_limit is not None:
            size = (4 * n + 2 * k_sn) * (cat.kind.size + cat.data_sn.size)
            if size > self.cold_soft_limit:
                # From nothing, the QP with the slacks costs an active-set method ~1000 iterations,
                # each O(variables x working rows): the caller's interior-point model is cheaper
                # for a large one, and ``seed`` takes the active set of its solution.
                self.last_gave_up = True
                raise SolverFailed("condensed subproblem: a large cold start that needs the slacks")
        if y is None:
            jerk, slack = self._solve_soft(problem, cat, qp)
            self.last_iterations += iters
            self._slacks_needed = bool(np.any(slack > SLACK_ZERO))
        else:
            jerk, slack = y, np.zeros(n + 2 * k_sn)
        return self._unpack(problem, lin, jerk, slack, qp.off)

    def _states(self, jerk: FloatArray, off: FloatArray) -> FloatArray:
        """(3, N, 3) p, v, a at slots 1..N from the jerks (N, 3): (15)-(17)."""
        return np.asarray(self.T @ jerk + off)

    def _values(self, cat: Catalogue, x_states: FloatArray, slack: FloatArray | None) -> FloatArray:
        val = np.einsum("ri,ri->r", cat.coef, x_states[cat.state, cat.slot - 1])
        if slack is not None:
            has = cat.slack >= 0
            val[has] += slack[cat.slack[has]]
        return val

    def _matrix(
        self, cat: Catalogue, rows: IntArray, qp: _Condensed, col_of: IntArray | None, r_s: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """A_y, lower, upper of the catalogue rows ``rows`` followed by the data rows.

        ``col_of`` maps each slack (n + 2K, full numbering) to its column, None without slacks.
        """
        n = self.n_slots
        n_slack = 0 if col_of is None else int(np.count_nonzero(col_of >= 0))
        n_var = n_slack + 3 * n
        k_d = cat.data_sn.size
        a = np.zeros((rows.size + k_d, n_var))
        st, sl = cat.state[rows], cat.slot[rows] - 1
        m_rows = qp.mats[st, sl]  # (r, N)
        coef = cat.coef[rows]
        for axis in range(3):
            col = n_slack + axis * n
            a[: rows.size, col : col + n] = coef[:, axis : axis + 1] * m_rows
        shift = np.einsum("ri,ri->r", coef, qp.off[st, sl])
        lower = cat.lower[rows] - shift
        upper = cat.upper[rows] - shift
        if col_of is not None:
            sc = cat.slack[rows]
            has = np.nonzero(sc >= 0)[0]
            a[has, col_of[sc[has]]] = 1.0 / r_s
        if k_d:
            for axis in range(3):
                col = n_slack + axis * n
                a[rows.size :, col : col + n] = cat.data_coef[:, :, axis] @ qp.mats[0]
            if col_of is not None:
                a[rows.size + np.arange(k_d), col_of[n + self.n_sensors + cat.data_sn]] = 1.0 / r_s
            lower = np.concatenate([lower, cat.data_lower - np.einsum("kni,ni->k", cat.data_coef, qp.off[0])])
            upper = np.concatenate([upper, np.full(k_d, BIG)])
        return a, np.maximum(lower, -BIG), np.minimum(upper, BIG)

    def _working_set(
        self, cat: Catalogue, qp: _Condensed, f: FloatArray, slacks: _Slacks | None, iter_limit: int | None = None
    ) -> tuple[FloatArray, FloatArray, IntArray, FloatArray, int]:
        """Solve on a growing working set until no catalogue row is violated.

        The working set starts from :meth:`_first_rows`; each round solves the QP of
        its rows (:meth:`_round_qp`, :meth:`_daqp`), evaluates every catalogue row on
        that solution and adds the violated ones. With ``slacks`` the first variables
        are those slacks, scaled. Returns y, the multipliers of (working rows, data
        rows), the working rows, all n + 2K slacks (zeros without or where unused),
        and the exit flag.
        """
        n = self.n_slots
        n_full = n + 2 * self.n_sensors
        n_slack = 0 if slacks is None else slacks.of.size
        in_set = self._first_rows(cat)
        scale = 1.0 + np.minimum(np.abs(cat.lower), np.abs(cat.upper))
        self.last_iterations = 0
        self.last_rounds = 0
        flag = 0
        y = np.zeros(n_slack + 3 * n)
        lam = np.zeros(0)
        rows = np.nonzero(in_set)[0]
        slack = np.zeros(n_full)
        active, active_upper = self._active, self._active_upper
        for rnd in range(MAX_ROUNDS + 1):
            if rnd == MAX_ROUNDS:
                in_set[:] = True  # give up growing: every row
            rows = np.nonzero(in_set)[0]
            round_qp = self._round_qp(cat, rows, qp, slacks, active, active_upper)
            y_out, flag, info, sense = self._daqp(f, round_qp, iter_limit)
            self.last_rounds = rnd + 1
            if flag not in DAQP_OK:
                break
            y = np.asarray(y_out, dtype=float)
            lam_all = np.asarray(info["lam"], dtype=float)
            act = (lam_all != 0.0) & (sense != DAQP_EQUALITY)
            active, active_upper = round_qp.codes[act], round_qp.codes[act & (lam_all > 0.0)]
            lam = lam_all[n_slack:]
            jerk = qp.jerks(y[n_slack:])
            if slacks is not None:
                slack = np.zeros(n_full)
                slack[slacks.of] = y[:n_slack] / slacks.r_s
            val = self._values(cat, self._states(jerk, qp.off), slack if slacks is not None else None)
            excess = np.maximum(cat.lower - val, val - cat.upper) / scale
            new = (excess > VIOLATION_TOL) & ~in_set
            if not np.any(new):
                break
            in_set |= new
        self.last_rows = int(rows.size + cat.data_sn.size)
        self._tried_rows = rows if slacks is None else None
        if flag in DAQP_OK:
            self._active, self._active_upper = active, active_upper
        return y, lam, rows, slack, int(flag)

    def _first_rows(self, cat: Catalogue) -> NDArray[np.bool_]:
        """The first working set: the equalities and the rows active at the last solution.

        The soft QP after a failed hard one starts from the rows the hard one found it
        needs (growing the working set again from the active set costs as many rounds);
        a cold start adds the rows its reference itself violates (its states by finite
        differences), which are likely to bind.
        """
        in_set = (cat.kind == EQ) | member(cat.code, self._active)
        if self._tried_rows is not None:
            in_set[self._tried_rows] = True
        elif self._active.size == 0 and self._ref_states is not None:
            val = self._values(cat, self._ref_states, None)
            in_set |= np.maximum(cat.lower - val, val - cat.upper) > 0.0
        return np.asarray(in_set, dtype=bool)

    def _round_qp(
        self,
        cat: Catalogue,
        rows: IntArray,
        qp: _Condensed,
        slacks: _Slacks | None,
        active: IntArray,
        active_upper: IntArray,
    ) -> _RoundQp:
        """DAQP's rows for the working rows ``rows`` and the data rows (after the slacks' bounds, if any).

        The senses start the active-set method warm: a row of the last active set
        starts active, at the bound it was at; the end state is equalities.
        """
        col_of, r_s = (None, 1.0) if slacks is None else (slacks.col_of, slacks.r_s)
        a, lower, upper = self._matrix(cat, rows, qp, col_of, r_s)
        codes = np.concatenate([cat.code[rows], row_code(DATA, 0, cat.data_sn)])
        kinds = np.concatenate([cat.kind[rows], np.full(cat.data_sn.size, DATA)])
        sense = np.where(kinds == EQ, DAQP_EQUALITY, 0).astype(np.int32)
        free = sense == 0
        up = member(codes, active_upper) & free
        lo = member(codes, active) & free & ~up
        sense[up] = DAQP_ACTIVE
        sense[lo] = DAQP_ACTIVE | DAQP_LOWER
        if slacks is not None:
            b_sense = np.where(member(slacks.codes, active), DAQP_ACTIVE | DAQP_LOWER, 0).astype(np.int32)
            sense = np.concatenate([b_sense, sense])
            lower = np.concatenate([slacks.lower, lower])
            upper = np.concatenate([slacks.upper, upper])
            codes = np.concatenate([slacks.codes, codes])
        return _RoundQp(a=a, lower=lower, upper=upper, sense=sense, codes=codes)

    def _daqp(
        self, f: FloatArray, qp: _RoundQp, iter_limit: int | None
    ) -> tuple[Any, int, dict[str, Any], NDArray[np.int32]]:
        """DAQP on one round's QP (identity Hessian in y): (y, exit flag, info, the senses it ran with).

        A warm start DAQP rejects (e.g. linearly dependent rows) is retried cold —
        but not after the iteration limit of a cold hard attempt: the caller goes
        to the slacks then.
        """
        import daqp

        limit = {} if iter_limit is None else {"iter_limit": iter_limit}
        if self._eye.shape[0] != f.size:
            self._eye = np.eye(f.size)
        sense = qp.sense.copy()
        y, _fval, flag, info = daqp.solve(self._eye, f, qp.a, qp.upper, qp.lower, sense, **limit)
        self.last_iterations += int(info.get("iterations", 0))
        warm = ((sense & DAQP_ACTIVE) != 0) & (sense != DAQP_EQUALITY)
        if flag not in DAQP_OK and flag != DAQP_ITER_LIMIT and np.any(warm):
            sense[warm] = 0
            y, _fval, flag, info = daqp.solve(self._eye, f, qp.a, qp.upper, qp.lower, sense, **limit)
            self.last_iterations += int(info.get("iterations", 0))
        return y, int(flag), info, sense

    def _solve_hard(
        self, problem: ScaProblem, cat: Catalogue, qp: _Condensed, iter_limit: int | None = None
    ) -> FloatArray | None:
        """The jerks of the QP without slacks; None unless they also solve the penalised QP."""
        y, lam, rows, _slack, flag = self._working_set(cat, qp, qp.f_jerk, None, iter_limit)
        if flag not in DAQP_OK or not self._within_penalties(problem, cat, lam, rows):
            return None
        self.last_soft = False
        self.last_infeasible = False
        return qp.jerks(y)

    def _within_penalties(self, problem: ScaProblem, cat: Catalogue, lam: FloatArray, rows: IntArray) -> bool:
        """True if the multipliers of the rows solved without slacks stay below their penalties."""
        cfg = problem.config
        mu = np.abs(lam)
        kind = np.concatenate([cat.kind[rows], np.full(cat.data_sn.size, DATA)])
        group = np.concatenate([cat.group[rows], cat.data_sn])
        obs = (kind == OBS_XY) | (kind == OBS_Z)
        rate = kind == RATE
        per_slot = np.bincount(group[obs], weights=mu[obs], minlength=self.n_slots + 1)
        per_rate = np.bincount(group[rate], weights=mu[rate], minlength=self.n_sensors)
        return not (
            np.any(per_slot > cfg.penalty_obstacle)
            or np.any(per_rate > cfg.penalty_rate)
            or np.any(mu[kind == DATA] > cfg.penalty_data)
        )

    def _solve_soft(self, problem: ScaProblem, cat: Catalogue, qp: _Condensed) -> tuple[FloatArray, FloatArray]:
        """The jerks and the slacks (n + 2K) of the QP with the slacks."""
        n, k_sn = self.n_slots, self.n_sensors
        r_s = float(np.sqrt(SLACK_WEIGHT * qp.pivot))
        cfg = problem.config
        # Only the slacks some catalogue row (or a constant row of slot N) uses are variables:
        # an unused one would sit at its bound and cost the active-set method an iteration.
        used = cat.slack_lower > 0.0
        used[cat.slack[cat.slack >= 0]] = True
        used[n + k_sn + cat.data_sn] = True
        slack_of = np.flatnonzero(used)
        penalty = np.concatenate(
            [np.full(n, cfg.penalty_obstacle), np.full(k_sn, cfg.penalty_rate), np.full(k_sn, cfg.penalty_data)]
        )
        f = np.concatenate([penalty[slack_of] / r_s, qp.f_jerk])
        n_slack = self.last_slack_vars = slack_of.size
        col_of = np.full(n + 2 * k_sn, -1, dtype=np.int64)
        col_of[slack_of] = np.arange(n_slack)
        slacks = _Slacks(
            of=slack_of,
            col_of=col_of,
            lower=cat.slack_lower[slack_of] * r_s,
            upper=np.full(n_slack, BIG),
            codes=slack_codes(slack_of, n),
            r_s=r_s,
        )
        y, _lam, _rows, slack, flag = self._working_set(cat, qp, f, slacks)
        if flag not in DAQP_OK:
            self.last_infeasible = flag == DAQP_INFEASIBLE
            self.forget()
            raise SolverFailed(f"condensed subproblem (daqp): exit flag {flag}")
        self.last_soft = True
        self.last_infeasible = False
        return qp.jerks(y[n_slack:]), np.maximum(slack, 0.0)

    def _unpack(
        self, problem: ScaProblem, lin: Linearization, jerk: FloatArray, slack: FloatArray, off: FloatArray
    ) -> QpSolution:
        n, k_sn = self.n_slots, self.n_sensors
        x = self._states(jerk, off)
        p = np.vstack([problem.p0, x[0]])
        v = np.vstack([problem.v0, x[1]])
        a = np.vstack([problem.a0, x[2]])
        # The end state holds to rounding; write the exact values back (as the sparse path does).
        p[n], v[n], a[n] = problem.goal, problem.v_end, problem.a_end
        s_obs, s_rate, s_data = slack[:n], slack[n : n + k_sn], slack[n + k_sn :]
        cfg = problem.config
        f1 = effort(problem.weights, v, a, jerk)
        prox = float(np.sum(lin.prox[1:, None] * (p[1:] - lin.p_ref[1:]) ** 2))
        obj = (
            problem.obj_scale * f1
            + prox
            + cfg.penalty_obstacle * float(np.sum(s_obs))
            + cfg.penalty_rate * float(np.sum(s_rate))
            + cfg.penalty_data * float(np.sum(s_data))
        )
        return QpSolution(
            p=p,
            v=v,
            a=a,
            j=jerk.copy(),
            objective=obj,
            effort=f1,
            slack_obstacle=np.concatenate([[0.0], s_obs]),
            slack_rate=s_rate,
            slack_data=s_data,
            status=QpStatus.OPTIMAL,
            solver_iterations=self.last_iterations,
        )
