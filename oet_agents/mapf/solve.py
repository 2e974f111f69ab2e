"""One entry point for the solvers, with time limits and the documented fallback chain.

``solve(problem, "cbs")`` runs optimal CBS; if it stops on its time or node limit, ECBS
(weight ``w``) runs, then prioritized planning. With fallbacks the budget is shared:
each solver of the chain may use at most ``SHARE`` of the time still left (CBS 60 %,
then ECBS 75 % of the rest, PA all of what remains), so a fallback always has time. The
result names the solver that produced the plan, the proven suboptimality bound, and every
attempt.
"""

from __future__ import annotations

import time
from typing import Literal

from oet_agents.mapf._kernel import warm_up
from oet_agents.mapf.cbs import SolverContext, solve_cbs, solve_ecbs
from oet_agents.mapf.plan import PlanResult, PlanValidationError, validate_plan
from oet_agents.mapf.prioritized import solve_pa
from oet_agents.mapf.problem import MAPFProblem

__all__ = ["FALLBACKS", "SOLVERS", "solve"]

Method = Literal["cbs", "ecbs", "pa"]
SOLVERS: tuple[str, ...] = ("cbs", "ecbs", "pa")
#: What runs after a solver stops on a limit.
FALLBACKS: dict[str, tuple[str, ...]] = {"cbs": ("ecbs", "pa"), "ecbs": ("pa",), "pa": ()}
#: Share of the remaining budget a solver may use when solvers follow it in the chain.
SHARE: dict[str, float] = {"cbs": 0.6, "ecbs": 0.75, "pa": 1.0}


def solve(
    problem: MAPFProblem,
    method: Method = "cbs",
    *,
    time_limit_s: float = 10.0,
    node_limit: int = 1_000_000,
    w: float = 1.2,
    fallback: bool = True,
    debug: bool = False,
) -> PlanResult:
    """Solve ``problem`` with ``method``, falling back on a limit (see the module docstring).

    Args:
        problem: The instance.
        method: ``"cbs"``, ``"ecbs"`` or ``"pa"``.
        time_limit_s: Wall-clock budget of the whole call, monotonic clock.
        node_limit: High-level node limit of CBS / ECBS.
        w: ECBS suboptimality weight (> 1).
        fallback: Run the fallback chain when ``method`` hits a limit.
        debug: Validate the plan with the independent validator before returning it.

    Raises:
        ValueError: for an unknown method or a bad limit.
        PlanValidationError: in debug mode, if a solver returned an invalid plan (a bug).
    """
    if method not in SOLVERS:
        raise ValueError(f"unknown method {method!r}: allowed {list(SOLVERS)}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s={time_limit_s!r} is invalid: allowed > 0")
    if not node_limit >= 1:
        raise ValueError(f"node_limit={node_limit!r} is invalid: allowed >= 1")
    warm_up()  # compiling the low level is not part of any solver's time
    t0 = time.monotonic()
    chain = (method, *(FALLBACKS[method] if fallback else ()))
    ctx = SolverContext(problem)
    attempts = []
    result: PlanResult | None = None
    for k, name in enumerate(chain):
        left = time_limit_s - (time.monotonic() - t0)
        if left <= 0 and result is not None:
            break
        left = max(left, 1e-3) * (SHARE[name] if k < len(chain) - 1 else 1.0)
        if name == "cbs":
            result = solve_cbs(problem, time_limit_s=left, node_limit=node_limit, context=ctx)
        elif name == "ecbs":
            result = solve_ecbs(problem, w=w, time_limit_s=left, node_limit=node_limit, context=ctx)
        else:
            result = solve_pa(problem, time_limit_s=left, context=ctx)
        attempts.append({"solver": name, "status": result.status, "runtime_s": result.runtime_s})
        if result.status not in ("timeout", "node_limit"):
            break
    assert result is not None
    result.attempts = attempts
    result.runtime_s = time.monotonic() - t0
    if debug and result.plan is not None:
        try:
            validate_plan(problem, result.plan)
        except PlanValidationError as err:
            raise PlanValidationError(f"{result.solver} returned an invalid plan: {err}") from err
    return result
