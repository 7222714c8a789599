"""MILP backends for a :class:`~swarm.planning.milp.PdpModel`: HiGHS (highspy) and Drake's branch-and-bound.

Both return a :class:`RawResult` (status, variable values, objective, bound); turning values into routes
and validating them is the caller's job (:func:`swarm.planning.solve.solve`).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from swarm.planning.milp import PdpModel

INF = float("inf")


@dataclass(frozen=True)
class RawResult:
    """What a backend found.

    Attributes:
        status: ``optimal``, ``feasible`` (incumbent, not proven), ``infeasible`` or ``unknown``.
        values: Variable values in the model's order (``None`` without a solution).
        objective: Objective (makespan) of ``values``.
        dual_bound: Best proven lower bound.
        gap: Relative gap ``(objective - bound) / objective`` (0 when proven).
        nodes: Branch-and-bound nodes explored, when the backend reports it.
        seconds: Wall time.
    """

    status: str
    values: np.ndarray | None
    objective: float | None
    dual_bound: float | None
    gap: float | None
    nodes: int | None
    seconds: float


@dataclass(frozen=True)
class ExportedLp:
    """The program as arrays: ``row_lower <= A v <= row_upper``, ``col_lower <= v <= col_upper``, min c.v."""

    col_cost: np.ndarray
    col_lower: np.ndarray
    col_upper: np.ndarray
    row_lower: np.ndarray
    row_upper: np.ndarray
    a_rows: np.ndarray
    a_cols: np.ndarray
    a_vals: np.ndarray
    integer: np.ndarray  # bool per column
    offset: float

    @property
    def num_rows(self) -> int:
        return len(self.row_lower)


def export(model: PdpModel, *, integer_q: bool = True) -> ExportedLp:
    """Export every constraint, bound and cost of ``model.prog`` to arrays.

    Integrality comes from the variable types (Drake binaries) plus ``model.integer_indices`` (the item counts,
    continuous in Drake). Raises ``AssertionError`` if the program holds anything that was not exported.
    """
    from pydrake.symbolic import Variable

    prog = model.prog
    nv = prog.num_vars()
    linear = list(prog.GetLinearConstraints())
    boxes = list(prog.bounding_box_constraints())
    all_constraints = list(prog.GetAllConstraints())
    assert len(all_constraints) == len(linear) + len(boxes), (
        f"the program has {len(all_constraints)} constraints but only {len(linear)} linear and {len(boxes)} "
        "bounding-box ones can be exported"
    )
    costs = list(prog.linear_costs())
    assert len(prog.GetAllCosts()) == len(costs), "only linear costs can be exported"
    col_lower = np.full(nv, -INF)
    col_upper = np.full(nv, INF)
    integer = np.zeros(nv, dtype=bool)
    for k in range(nv):
        if prog.decision_variable(k).get_type() == Variable.Type.BINARY:
            col_lower[k], col_upper[k] = 0.0, 1.0
            integer[k] = True
    if integer_q:
        integer[model.integer_indices] = True
    for b in boxes:
        idx = prog.FindDecisionVariableIndices(b.variables())
        ev = b.evaluator()
        col_lower[idx] = np.maximum(col_lower[idx], ev.lower_bound())
        col_upper[idx] = np.minimum(col_upper[idx], ev.upper_bound())
    rows, cols, vals, lo, hi = [], [], [], [], []
    n_rows = 0
    for b in linear:
        ev = b.evaluator()
        idx = np.asarray(prog.FindDecisionVariableIndices(b.variables()))
        a = ev.get_sparse_A().tocoo()
        rows.append(a.row + n_rows)
        cols.append(idx[a.col])
        vals.append(a.data)
        lo.append(ev.lower_bound())
        hi.append(ev.upper_bound())
        n_rows += ev.num_constraints()
    expected = sum(b.evaluator().num_constraints() for b in linear)
    assert n_rows == expected, f"exported {n_rows} rows of the program's {expected}"
    from pydrake.solvers import BoundingBoxConstraint

    model_rows = sum(
        b.evaluator().num_constraints()
        for group in model.constraints.values()
        for b in group
        if not isinstance(b.evaluator(), BoundingBoxConstraint)
    )
    assert model_rows == n_rows, f"the model's restriction groups hold {model_rows} rows, {n_rows} exported"
    cost = np.zeros(nv)
    offset = 0.0
    for c in costs:
        idx = prog.FindDecisionVariableIndices(c.variables())
        cost[idx] += c.evaluator().a()
        offset += c.evaluator().b()
    cat = np.concatenate
    return ExportedLp(
        col_cost=cost,
        col_lower=col_lower,
        col_upper=col_upper,
        row_lower=cat(lo) if lo else np.zeros(0),
        row_upper=cat(hi) if hi else np.zeros(0),
        a_rows=cat(rows).astype(np.int64) if rows else np.zeros(0, np.int64),
        a_cols=cat(cols).astype(np.int64) if cols else np.zeros(0, np.int64),
        a_vals=cat(vals) if vals else np.zeros(0),
        integer=integer,
        offset=offset,
    )


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """Silence file descriptor 1 (HiGHS prints its banner from C when the first ``Highs`` is created)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def new_highs():
    """A quiet ``highspy.Highs`` (no banner on stdout, no log)."""
    import highspy

    with _stdout_silenced():
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    return h


def _status_from(objective: float | None, bound: float | None, proven: bool) -> tuple[str, float | None]:
    if objective is None:
        return "unknown", None
    if proven:
        return "optimal", 0.0
    if bound is None or not np.isfinite(bound):
        return "feasible", None
    gap = max(0.0, objective - bound) / max(abs(objective), 1e-9)
    return "feasible", gap


def solve_highs(
    model: PdpModel,
    *,
    time_limit_s: float = 60.0,
    mip_rel_gap: float = 1e-6,
    warm_start: np.ndarray | None = None,
    integer_q: bool = True,
    relax: bool = False,
    seed: int = 0,
) -> RawResult:
    """Solve with HiGHS (single thread, fixed random seed: reproducible).

    Args:
        model: The program.
        time_limit_s: Wall-clock limit.
        mip_rel_gap: Stop when ``(incumbent - bound) / incumbent`` falls below this.
        warm_start: A full variable vector (e.g. from the heuristic) given to HiGHS as a starting incumbent.
        integer_q: Mark item counts integer (the default; see :mod:`swarm.planning.milp`).
        relax: Drop all integrality (the LP relaxation; its optimum is the root bound).
        seed: HiGHS ``random_seed``.
    """
    import highspy

    t0 = time.perf_counter()
    ex = export(model, integer_q=integer_q)
    h = new_highs()
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", int(seed))
    h.setOptionValue("time_limit", float(max(time_limit_s, 0.01)))
    h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
    lp = highspy.HighsLp()
    nv = len(ex.col_cost)
    lp.num_col_ = nv
    lp.num_row_ = ex.num_rows
    lp.col_cost_ = ex.col_cost
    lp.col_lower_ = ex.col_lower
    lp.col_upper_ = ex.col_upper
    lp.row_lower_ = ex.row_lower
    lp.row_upper_ = ex.row_upper
    lp.offset_ = ex.offset
    import scipy.sparse as sp

    a = sp.csc_matrix((ex.a_vals, (ex.a_rows, ex.a_cols)), shape=(ex.num_rows, nv))
    a.sum_duplicates()
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.num_col_ = nv
    lp.a_matrix_.num_row_ = ex.num_rows
    lp.a_matrix_.start_ = a.indptr
    lp.a_matrix_.index_ = a.indices
    lp.a_matrix_.value_ = a.data
    if not relax:
        lp.integrality_ = [
            highspy.HighsVarType.kInteger if flag else highspy.HighsVarType.kContinuous for flag in ex.integer
        ]
    h.passModel(lp)
    if warm_start is not None and not relax:
        sol = highspy.HighsSolution()
        sol.col_value = list(map(float, warm_start))
        sol.value_valid = True
        h.setSolution(sol)
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    seconds = time.perf_counter() - t0
    S = highspy.HighsModelStatus
    if status in (S.kInfeasible,):
        return RawResult("infeasible", None, None, None, None, int(info.mip_node_count), seconds)
    has_solution = info.primal_solution_status == 2  # kSolutionStatusFeasible
    values = np.asarray(h.getSolution().col_value) if has_solution else None
    objective = float(info.objective_function_value) if has_solution else None
    if relax:
        ok = status == S.kOptimal
        return RawResult("optimal" if ok else "unknown", values, objective, objective, 0.0, 0, seconds)
    bound = float(info.mip_dual_bound) if np.isfinite(info.mip_dual_bound) else None
    proven = status == S.kOptimal and has_solution
    st, gap = _status_from(objective, bound, proven)
    if proven:
        gap = float(info.mip_gap) if np.isfinite(info.mip_gap) else 0.0
    if status == S.kUnboundedOrInfeasible and not has_solution:
        st = "infeasible"
    return RawResult(st, values, objective, bound, gap, int(info.mip_node_count), seconds)


def solve_drake_bnb(model: PdpModel, *, max_explored_nodes: int = 20000) -> RawResult:
    """Solve with Drake's ``MixedIntegerBranchAndBound`` over CLP (branches on the binaries only).

    The item counts q stay continuous here; that is exact for this model (see :mod:`swarm.planning.milp`).
    Drake reports neither a node count nor a time limit; ``max_explored_nodes`` caps the tree.
    """
    from pydrake.solvers import ClpSolver, MixedIntegerBranchAndBound, SolutionResult

    t0 = time.perf_counter()
    options = MixedIntegerBranchAndBound.Options()
    options.max_explored_nodes = int(max_explored_nodes)
    bnb = MixedIntegerBranchAndBound(model.prog, ClpSolver().solver_id(), options)
    result = bnb.Solve()
    seconds = time.perf_counter() - t0
    if result == SolutionResult.kInfeasibleConstraints:
        return RawResult("infeasible", None, None, None, None, None, seconds)
    if result != SolutionResult.kSolutionFound:
        return RawResult("unknown", None, None, None, None, None, seconds)
    values = np.asarray(bnb.GetSolution(model.variables))
    objective = float(bnb.GetOptimalCost())
    return RawResult("optimal", values, objective, objective, 0.0, None, seconds)
