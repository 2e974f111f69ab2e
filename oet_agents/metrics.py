"""Run one episode of a policy on a parallel env and measure it."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from oet_agents.policy import Policy
from oet_gym.task.snapshot import ARRIVED, COLLIDED, ESCAPED, TaskSnapshot

#: ``on_decision(observations, infos, actions)`` hook of :func:`run_episode`.
DecisionHook = Callable[[Mapping[str, Any], Mapping[str, Any], Mapping[str, int]], None]


@dataclass
class EpisodeMetrics:
    """Outcome of one episode.

    Attributes:
        seed: Reset seed.
        n_agents: Number of beads.
        steps: Env steps taken.
        success: True if every bead arrived.
        arrived: Beads that arrived.
        escapes: Beads lost by escape.
        collisions: Beads lost by collision.
        makespan: Step at which the last bead arrived (or ``steps`` if not all did).
        sum_of_costs: Sum over beads of their trap path length in cells.
        decision_time_ms: Median and 95th percentile of the policy's time per step.
        path_lengths: Per bead path length in cells.
        decision_times_ms: The policy's time for every step, in step order.
    """

    seed: int | None
    n_agents: int
    steps: int
    success: bool
    arrived: int
    escapes: int
    collisions: int
    makespan: int
    sum_of_costs: float
    decision_time_ms: dict[str, float]
    path_lengths: list[float] = field(default_factory=list)
    decision_times_ms: list[float] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return asdict(self)

    def summary(self) -> str:
        """One human-readable paragraph."""
        return (
            f"success={self.success}  arrived={self.arrived}/{self.n_agents}  "
            f"escapes={self.escapes}  "
            f"collisions={self.collisions}  steps={self.steps}  makespan={self.makespan}  "
            f"sum_of_costs={self.sum_of_costs:.1f} cells  decision time median="
            f"{self.decision_time_ms['median']:.2f} ms p95={self.decision_time_ms['p95']:.2f} ms"
        )


def run_episode(
    env: Any,
    policy: Policy,
    seed: int | None = None,
    on_step: Callable[[TaskSnapshot], None] | None = None,
    *,
    on_decision: DecisionHook | None = None,
) -> EpisodeMetrics:
    """Run ``policy`` on a PettingZoo parallel ``env`` until no agent is left.

    Args:
        env: A parallel env (simulator or rig).
        policy: Any :class:`~oet_agents.policy.Policy`.
        seed: Reset seed for the env and the policy.
        on_step: Called with the snapshot after reset and after every step (recording).
        on_decision: Called as ``on_decision(observations, infos, actions)`` after every
            ``policy.act`` and before the step, outside the timed region (evaluation uses it
            to ask an expert for its actions on the same inputs).
    """
    observations, infos = env.reset(seed=seed)
    policy.reset(seed=seed)
    snap: TaskSnapshot = next(iter(infos.values()))["snapshot"]
    if on_step is not None:
        on_step(snap)
    lengths = np.zeros(snap.n_agents)
    last_arrival = 0
    times = []
    steps = 0
    while env.agents:
        t0 = time.perf_counter()
        actions = policy.act(observations, infos)
        times.append((time.perf_counter() - t0) * 1e3)
        if on_decision is not None:
            on_decision(observations, infos, actions)
        before = snap.cells.copy()
        observations, _, _, _, infos = env.step(actions)
        steps += 1
        if infos:
            snap = next(iter(infos.values()))["snapshot"]
        else:
            snap = env.snapshot
        lengths += np.hypot(*(snap.cells - before).T)
        if any(i.get("event") == "arrived" for i in infos.values()):
            last_arrival = steps
        if on_step is not None:
            on_step(snap)
    status = snap.status
    success = bool((status == ARRIVED).all())
    return EpisodeMetrics(
        seed=seed,
        n_agents=snap.n_agents,
        steps=steps,
        success=success,
        arrived=int((status == ARRIVED).sum()),
        escapes=int((status == ESCAPED).sum()),
        collisions=int((status == COLLIDED).sum()),
        makespan=last_arrival if success else steps,
        sum_of_costs=float(lengths.sum()),
        decision_time_ms={
            "median": float(np.median(times)) if times else 0.0,
            "p95": float(np.percentile(times, 95)) if times else 0.0,
        },
        path_lengths=[float(v) for v in lengths],
        decision_times_ms=times,
    )
