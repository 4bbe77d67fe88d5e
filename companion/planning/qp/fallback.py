"""The fallback rules between QP backends.

Two rules, both for numerical failures only (a certificate of infeasibility is an
answer, not a failure):

- inside one SCA iteration, :class:`DenseWithSparseFallback`: the dense DAQP
  solve, and the sparse PIQP model of the same subproblem when the active-set
  method fails (cycling, a numerically poor active set) or declines a large cold
  start that needs the slacks (:data:`COLD_SOFT_LIMIT`; DAQP then continues
  warm from the interior point's active set);
- for a whole SCA run, :func:`reference_fallback`: a run whose embedded solver
  failed is repeated once with the CVXPY reference — unless the failure was a
  certificate, the run already used the reference, or its end state moves (a
  receding-horizon head, which only the dense and sparse models state).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.planning.qp.dense_daqp import DenseDaqpSolver
from companion.planning.qp.protocol import QpBackend, QpSolution, QpSolver
from companion.planning.qp.reference_cvxpy import ReferenceCvxpySolver
from companion.planning.qp.sparse_piqp import SparsePiqpSolver
from companion.planning.sca import Linearization, ScaProblem
from uavdc.errors import SolverFailed

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ["COLD_SOFT_LIMIT", "DenseWithSparseFallback", "reference_fallback"]

# Variables x rows above which a cold start that needs the slacks goes to sparse PIQP (measured:
# N = 100 with 8 SNs ~1000 DAQP iterations, 166 ms, against 88 ms; N = 76 with one SN 36 ms
# against ~20 ms but cheaper overall when the next iterations stay warm from DAQP's own set).
COLD_SOFT_LIMIT = 1_000_000


class DenseWithSparseFallback:
    """The dense DAQP solve; the sparse PIQP model of the same subproblem when it fails.

    ``sparse_for`` hands out the sparse structure for a problem (the pool's, so it is
    built once and reused).
    """

    def __init__(self, problem: ScaProblem, sparse_for: Callable[[ScaProblem], SparsePiqpSolver]) -> None:
        self.dense = DenseDaqpSolver(problem)
        self.dense.cold_soft_limit = COLD_SOFT_LIMIT
        self._sparse_for = sparse_for
        self.last_infeasible = False
        self.fallbacks = 0  # solves the sparse model took over after a failure

    def compatible(self, problem: ScaProblem) -> bool:
        return self.dense.compatible(problem)

    def seed_if_cold(self, problem: ScaProblem, lin: Linearization, sol: QpSolution) -> bool:
        """Start the dense solve from the rows active at ``sol`` when no active set is kept; True if it did.

        For a new horizon whose reference already is a plan (a polish): from nothing, its first
        solve would be a large cold start, left to the interior point (multi-sensor, 142 slots:
        about 100 ms of a 250 ms polish); from the plan's own active rows DAQP starts warm.
        """
        if self.dense.has_active_set:
            return False
        self.dense.seed(problem, lin, sol)
        return True

    def solve(self, problem: ScaProblem, lin: Linearization) -> QpSolution:
        try:
            sol = self.dense.solve(problem, lin)
        except SolverFailed:
            # A large cold start with slacks (left to the interior point, whose active set then
            # starts the next solve), cycling or a numerically poor active set.
            gave_up = self.dense.last_gave_up
            if not gave_up:
                self.fallbacks += 1
                self.dense.forget()
            sparse = self._sparse_for(problem)
            try:
                sol = sparse.solve(problem, lin)
            finally:
                self.last_infeasible = sparse.last_infeasible
            if gave_up:
                self.dense.seed(problem, lin, sol)
            return sol
        self.last_infeasible = False
        return sol


def reference_fallback(backend: QpBackend, problem: ScaProblem, failed: QpSolver) -> QpSolver | None:
    """The solver to repeat a failed SCA run with (the CVXPY reference), or None: the failure stands.

    None when ``backend`` already is the reference, when the problem's end state
    moves (the reference model ends at rest: no fallback for a receding head), or
    when ``failed`` certified the subproblem infeasible after a fresh setup (the
    reference model would agree).
    """
    if backend is QpBackend.REFERENCE_CVXPY or problem.moving_end or failed.last_infeasible:
        return None
    return ReferenceCvxpySolver()
