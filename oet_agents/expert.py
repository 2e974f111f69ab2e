"""The expert policies: CBS, ECBS and prioritized planning with rolling re-planning.

``make_policy("cbs")`` (or ``"ecbs"``, ``"pa"``) builds an :class:`ExpertPolicy`. At each
step it reads the snapshot, keeps its current plan while the plan is still valid, and
plans again from the snapshot when it is not:

* a bead is not on the cell the plan has for it now (it deviated, or the plan is new);
* the set of active beads changed in a way the plan did not foresee (a bead failed or
  was knocked out of its goal);
* the env re-assigned goals (a bead's goal differs from the plan's);
* debris (impurities, failed beads) now covers a cell the plan still has to visit, or
  comes within half of ``debris_margin_um`` of the next one.

A bead whose goal is under debris right now plans to hold its cell, and the expert plans
again at the next step.

Plans keep ``debris_margin_um`` (default 5 µm, two steps of the fastest default drift of
5 µm/s over a 0.5 s period) clear of debris, so a plan survives a few steps of drift.

Each plan is a call of :func:`oet_agents.mapf.solve` with the method's time limit and
the fallback chain (CBS → ECBS → PA). If no plan is found, the beads take the greedy
baseline's moves for that step (:class:`oet_agents.baselines.GreedyPolicy`) and the
policy tries again at the next step. The policy reads only observations and infos, so
it runs unchanged on the simulator and the rig.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from oet_agents.baselines import GreedyPolicy
from oet_agents.mapf import MAPFProblem, PlanResult, solve
from oet_agents.policy import BasePolicy, register_policy
from oet_gym.actions import delta_to_action
from oet_gym.task.grid import inflated_disc_masks
from oet_gym.task.snapshot import ACTIVE, TaskSnapshot
from oet_gym.types import AgentID

__all__ = ["ExpertPolicy"]


class ExpertPolicy(BasePolicy):
    """Rolling-horizon expert over the MAPF solvers (see the module docstring)."""

    def __init__(
        self,
        method: str = "cbs",
        time_limit_s: float = 1.0,
        w: float = 1.2,
        fallback: bool = True,
        debris_margin_um: float = 5.0,
        safety_margin_um: float = 1.0,
        node_limit: int = 1_000_000,
        debug: bool = False,
        seed: int | None = None,
    ) -> None:
        """Create the expert.

        Args:
            method: ``"cbs"``, ``"ecbs"`` or ``"pa"``.
            time_limit_s: Budget of one planning call (all fallbacks included).
            w: ECBS suboptimality weight.
            fallback: Use the fallback chain when the method hits its limit.
            debris_margin_um: Extra inflation of debris when planning (drift per step).
            safety_margin_um: Added to the safe distances when planning. The calibrated
                r_s are quasi-static (traps brought together slowly); two traps moving in
                parallel just outside r_s can still lose a bead on the physics backend
                (seen for two 20 µm beads moving side by side 31.6 µm apart, r_s 31.0 µm).
            node_limit: High-level node limit of CBS / ECBS per planning call. With a
                generous ``time_limit_s`` it makes the expert's choices independent of
                the machine's speed (time-outs depend on the wall clock).
            debug: Validate every plan with the independent validator.
            seed: Seed of the greedy fallback's generator.
        """
        super().__init__(seed)
        if method not in ("cbs", "ecbs", "pa"):
            raise ValueError(f"method={method!r} is invalid: allowed 'cbs', 'ecbs', 'pa'")
        if not time_limit_s > 0:
            raise ValueError(f"time_limit_s={time_limit_s!r} is invalid: allowed > 0")
        if not debris_margin_um >= 0:
            raise ValueError(f"debris_margin_um={debris_margin_um!r} is invalid: allowed >= 0")
        if not safety_margin_um >= 0:
            raise ValueError(f"safety_margin_um={safety_margin_um!r} is invalid: allowed >= 0")
        self.safety_margin_um = float(safety_margin_um)
        if not (isinstance(node_limit, int) and node_limit >= 1):
            raise ValueError(f"node_limit={node_limit!r} is invalid: allowed an integer >= 1")
        self.node_limit = node_limit
        self.method = method
        self.time_limit_s = float(time_limit_s)
        self.w = float(w)
        self.fallback = bool(fallback)
        self.debris_margin_um = float(debris_margin_um)
        self.debug = bool(debug)
        self._greedy = GreedyPolicy(seed=seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Forget the plan (and reseed the greedy fallback)."""
        super().reset(seed)
        self._greedy.reset(seed)
        self._plan: dict[int, np.ndarray] = {}
        self._plan_step = 0
        self._plan_goals: dict[int, tuple[int, int]] = {}
        self._failed = 0
        #: Every planning call of the episode: (step, result).
        self.history: list[tuple[int, PlanResult]] = []

    # ------------------------------------------------------------------ policy
    def _act(
        self, snapshot: TaskSnapshot, agents: list[AgentID], masks: dict[AgentID, np.ndarray]
    ) -> dict[AgentID, int]:
        if not self._valid(snapshot):
            self._replan(snapshot)
        if not self._plan:
            return self._greedy._act(snapshot, agents, masks)
        k = snapshot.step - self._plan_step
        out = {}
        for agent in agents:
            path = self._plan.get(snapshot.index(agent))
            if path is None or k + 1 >= len(path):
                out[agent] = 0
                continue
            d = path[k + 1] - path[k]
            out[agent] = delta_to_action(int(d[0]), int(d[1]))
        return out

    @property
    def last_result(self) -> PlanResult | None:
        """The result of the latest planning call."""
        return self.history[-1][1] if self.history else None

    # ------------------------------------------------------------------ planning
    def _replan(self, snapshot: TaskSnapshot) -> None:
        active = [int(i) for i in np.flatnonzero(snapshot.status == ACTIVE)]
        result = self._solve(snapshot, active, self.debris_margin_um)
        if result.plan is None and self.debris_margin_um > 0 and len(snapshot.debris):
            # the margin may be what blocks: try once more on the bare debris
            result = self._solve(snapshot, active, 0.0)
        self.history.append((snapshot.step, result))
        self._plan_step = snapshot.step
        self._failed = int((snapshot.status >= 2).sum())
        if result.plan is None:
            self._plan = {}
            self._plan_goals = {}
            return
        self._plan = {b: np.asarray(p) for b, p in zip(active, result.plan.paths, strict=True)}
        self._plan_goals = {
            b: (int(snapshot.goals[b][0]), int(snapshot.goals[b][1])) for b in active
        }

    def _solve(self, snapshot: TaskSnapshot, active: list[int], debris_margin: float) -> PlanResult:
        problem = MAPFProblem.from_snapshot(
            snapshot,
            agents=active,
            debris_margin_um=debris_margin,
            safety_margin_um=self.safety_margin_um,
        )
        return solve(
            _hold_blocked_goals(problem),
            self.method,  # type: ignore[arg-type]
            time_limit_s=self.time_limit_s,
            node_limit=self.node_limit,
            w=self.w,
            fallback=self.fallback,
            debug=self.debug,
        )

    def _valid(self, snapshot: TaskSnapshot) -> bool:
        if not self._plan:
            return False
        k = snapshot.step - self._plan_step
        if k < 0 or int((snapshot.status >= 2).sum()) != self._failed:
            return False
        active = np.flatnonzero(snapshot.status == ACTIVE)
        for b in active.tolist():
            path = self._plan.get(b)
            if path is None or k >= len(path):
                return False
            if tuple(int(v) for v in snapshot.cells[b]) != tuple(int(v) for v in path[k]):
                return False
            if tuple(int(v) for v in snapshot.goals[b]) != self._plan_goals[b]:
                return False
        if len(snapshot.debris):
            return self._clear_of_debris(snapshot, active, k)
        return True

    def _clear_of_debris(self, snapshot: TaskSnapshot, active: np.ndarray, k: int) -> bool:
        """The rest of the plan avoids the debris (the next cell with half the margin)."""
        d = snapshot.debris
        shape = snapshot.grid_shape
        now = inflated_disc_masks(d[:, :2], d[:, 2], snapshot.bead_radii, snapshot.cell_um, shape)
        soon = inflated_disc_masks(
            d[:, :2],
            d[:, 2] + 0.5 * self.debris_margin_um,
            snapshot.bead_radii,
            snapshot.cell_um,
            shape,
        )
        for b in active.tolist():
            t = int(snapshot.agent_types[b])
            rest = self._plan[b][k + 1 :]
            if not len(rest):
                continue
            if now[t, rest[:, 0], rest[:, 1]].any() or soon[t, rest[0, 0], rest[0, 1]]:
                return False
        return True


def _hold_blocked_goals(problem: MAPFProblem) -> MAPFProblem:
    """Beads whose goal debris covers right now plan to hold their cell instead.

    The goal differs from the snapshot's, so the expert plans again at the next step,
    when the debris may have drifted off.
    """
    kinds, goals = problem.kinds, problem.goals
    blocked = ~problem.free[kinds, goals[:, 0], goals[:, 1]]
    if not blocked.any():
        return problem
    new_goals = np.where(blocked[:, None], problem.starts, goals)
    return dataclasses.replace(problem, goals=new_goals)


def _factory(method: str) -> Any:
    def make(**kwargs: Any) -> ExpertPolicy:
        return ExpertPolicy(method=method, **kwargs)

    make.__name__ = f"make_{method}"
    return make


for _method in ("cbs", "ecbs", "pa"):
    register_policy(_method, _factory(_method))
