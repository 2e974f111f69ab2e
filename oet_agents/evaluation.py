"""Evaluate a policy over many seeded episodes: the paper's SR, PI and AR, and more.

The metrics follow Sec. IV-B of the paper ("Metrics for Evaluation"); ``docs/evaluation.md``
quotes the definitions and says where ours differ:

- **SR**, success rate: the fraction of episodes in which every bead reached a goal.
- **PI**, path increase: ``(L_policy - L_expert) / L_expert`` with ``L`` the summed trap
  path length of all beads, the expert rolled out on the same seed; defined only for
  episodes where both the policy and the expert succeed, averaged over those.
- **AR**, accuracy rate: at every step of the policy's own rollout the expert is asked for
  its actions on the same ``(observations, infos)``; AR is the fraction of agent-steps on
  which the two agree, pooled over all agent-steps of all episodes.

plus makespan, sum of costs, escapes, collisions and the policy's decision time per step.

>>> from oet_agents import evaluate
>>> result = evaluate("greedy", {"bead_counts": (2, 2, 2), "backend": "kinematic"},
...                   episodes=4, expert="greedy", progress=False)   # doctest: +SKIP
>>> print(result.table())                                           # doctest: +SKIP
"""

from __future__ import annotations

import copy
import json
import multiprocessing
import pickle
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from oet_agents.metrics import DecisionHook, EpisodeMetrics, run_episode
from oet_agents.policy import Policy, make_policy

__all__ = [
    "TIMING_FIELDS",
    "EnvSpec",
    "EpisodeRecord",
    "EvaluationResult",
    "EvaluationSummary",
    "PolicySpec",
    "evaluate",
]

#: A policy object, a registered name, or ``(name, kwargs)`` for :func:`make_policy`.
PolicySpec = Policy | str | tuple[str, Mapping[str, Any]]
#: A config mapping for :func:`oet_gym.parallel_env`, or a zero-argument env factory.
EnvSpec = Mapping[str, Any] | Callable[[], Any]

#: Episodes evaluated when neither ``episodes`` nor ``seeds`` is given.
DEFAULT_EPISODES = 10

#: Fields of :class:`EpisodeRecord` that hold wall-clock measurements (they differ between
#: runs; every other field is a deterministic function of the seed).
TIMING_FIELDS = ("decision_time_median_ms", "decision_time_p95_ms", "decision_times_ms")


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluated episode.

    Attributes:
        seed: Reset seed of the env and of the policies.
        n_agents: Number of beads.
        steps: Env steps the policy's episode took.
        success: True if every bead arrived.
        arrived: Beads that arrived.
        escapes: Beads lost by escape.
        collisions: Beads lost by collision.
        makespan: Step of the last arrival (``steps`` if not every bead arrived).
        sum_of_costs: Summed trap path length of all beads, in cells (diagonal = √2).
        expert_success: The expert's own rollout on this seed succeeded (None: no expert).
        expert_makespan: Makespan of the expert's rollout (None: no expert).
        expert_sum_of_costs: Summed path length of the expert's rollout (None: no expert).
        path_increase: ``(sum_of_costs - expert_sum_of_costs) / expert_sum_of_costs``
            when both succeeded (and the expert moved at all), else None.
        ar_agreements: Agent-steps of the policy's rollout on which the expert chose the
            same action (None: no expert).
        ar_decisions: Agent-steps of the policy's rollout (None: no expert).
        decision_time_median_ms: Median of the policy's time per step.
        decision_time_p95_ms: 95th percentile of the policy's time per step.
        decision_times_ms: The policy's time for every step (timing; pooled by the summary).
        policy_stats: The policy's ``stats()`` after the episode, for policies that have
            one (the shield's counters of replaced actions), else None.
    """

    seed: int
    n_agents: int
    steps: int
    success: bool
    arrived: int
    escapes: int
    collisions: int
    makespan: int
    sum_of_costs: float
    expert_success: bool | None
    expert_makespan: int | None
    expert_sum_of_costs: float | None
    path_increase: float | None
    ar_agreements: int | None
    ar_decisions: int | None
    decision_time_median_ms: float
    decision_time_p95_ms: float
    decision_times_ms: list[float] = field(default_factory=list, repr=False)
    policy_stats: dict[str, float] | None = None

    @property
    def accuracy_rate(self) -> float | None:
        """This episode's AR: ``ar_agreements / ar_decisions`` (None: no expert or no step)."""
        if self.ar_agreements is None or not self.ar_decisions:
            return None
        return self.ar_agreements / self.ar_decisions

    def without_timing(self) -> dict[str, Any]:
        """Every field except the wall-clock ones (:data:`TIMING_FIELDS`)."""
        return {k: v for k, v in asdict(self).items() if k not in TIMING_FIELDS}


def _quartiles(values: Sequence[float]) -> tuple[float, float, float] | None:
    """25th, 50th and 75th percentiles of ``values`` (None if empty)."""
    if not values:
        return None
    q1, q2, q3 = (float(q) for q in np.percentile(values, [25, 50, 75]))
    return q1, q2, q3


@dataclass(frozen=True)
class EvaluationSummary:
    """Aggregates over the episodes of an :class:`EvaluationResult`.

    Attributes:
        episodes: Number of episodes.
        successes: Episodes in which every bead arrived.
        success_rate: SR = ``successes / episodes``.
        arrived_fraction: Mean over episodes of the fraction of beads that arrived.
        path_increase: PI: mean of the per-episode path increases over the episodes where
            both the policy and the expert succeeded (None: no expert or no such episode).
        path_increase_episodes: Number of episodes PI is averaged over.
        path_increase_quartiles: The 25th, 50th and 75th percentiles of those per-episode
            path increases (the mean is pulled up by a few long episodes; None as PI).
        accuracy_rate: AR: agreeing agent-steps over all agent-steps, pooled over every
            episode (None: no expert).
        ar_decisions: Agent-steps AR is computed over (None: no expert).
        expert_success_rate: SR of the expert's own rollouts (None: no expert).
        makespan_mean: Mean makespan over the successful episodes (None: none succeeded).
        sum_of_costs_mean: Mean sum of costs over the successful episodes (None: none).
        escapes_total: Beads lost by escape, all episodes.
        collisions_total: Beads lost by collision, all episodes.
        escapes_mean: Escapes per episode.
        collisions_mean: Collisions per episode.
        steps_total: Policy steps over all episodes.
        decision_time_median_ms: Median of the policy's time per step over all steps.
        decision_time_p95_ms: 95th percentile of the policy's time per step over all steps.
    """

    episodes: int
    successes: int
    success_rate: float
    arrived_fraction: float
    path_increase: float | None
    path_increase_episodes: int
    path_increase_quartiles: tuple[float, float, float] | None
    accuracy_rate: float | None
    ar_decisions: int | None
    expert_success_rate: float | None
    makespan_mean: float | None
    sum_of_costs_mean: float | None
    escapes_total: int
    collisions_total: int
    escapes_mean: float
    collisions_mean: float
    steps_total: int
    decision_time_median_ms: float | None
    decision_time_p95_ms: float | None

    @classmethod
    def of(cls, records: Sequence[EpisodeRecord]) -> EvaluationSummary:
        """Aggregate ``records`` (at least one)."""
        n = len(records)
        won = [r for r in records if r.success]
        pis = [r.path_increase for r in records if r.path_increase is not None]
        with_expert = [r for r in records if r.ar_decisions is not None]
        agreements = sum(r.ar_agreements or 0 for r in with_expert)
        decisions = sum(r.ar_decisions or 0 for r in with_expert)
        times = [t for r in records for t in r.decision_times_ms]
        return cls(
            episodes=n,
            successes=len(won),
            success_rate=len(won) / n,
            arrived_fraction=float(np.mean([r.arrived / r.n_agents for r in records])),
            path_increase=float(np.mean(pis)) if pis else None,
            path_increase_episodes=len(pis),
            path_increase_quartiles=_quartiles(pis),
            accuracy_rate=agreements / decisions if with_expert and decisions else None,
            ar_decisions=decisions if with_expert else None,
            expert_success_rate=(
                sum(bool(r.expert_success) for r in with_expert) / n if with_expert else None
            ),
            makespan_mean=float(np.mean([r.makespan for r in won])) if won else None,
            sum_of_costs_mean=float(np.mean([r.sum_of_costs for r in won])) if won else None,
            escapes_total=sum(r.escapes for r in records),
            collisions_total=sum(r.collisions for r in records),
            escapes_mean=sum(r.escapes for r in records) / n,
            collisions_mean=sum(r.collisions for r in records) / n,
            steps_total=sum(r.steps for r in records),
            decision_time_median_ms=float(np.median(times)) if times else None,
            decision_time_p95_ms=float(np.percentile(times, 95)) if times else None,
        )


@dataclass(frozen=True)
class EvaluationResult:
    """Per-episode records and their aggregates; see :func:`evaluate`.

    Attributes:
        policy: Label of the evaluated policy.
        expert: Label of the expert (None: PI and AR not computed).
        env: The env config mapping (JSON-friendly), or a description of the env factory.
        records: One record per seed, in the order of ``seeds``.
        summary: Aggregates of ``records`` (computed from them).
    """

    policy: str
    expert: str | None
    env: Any
    records: tuple[EpisodeRecord, ...]
    summary: EvaluationSummary = field(init=False)

    def __post_init__(self) -> None:
        if not self.records:
            raise ValueError("records=() is invalid: allowed at least one episode record")
        object.__setattr__(self, "records", tuple(self.records))
        object.__setattr__(self, "summary", EvaluationSummary.of(self.records))

    @property
    def seeds(self) -> list[int]:
        """The episode seeds, in order."""
        return [r.seed for r in self.records]

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: labels, env, summary and per-episode records."""
        return {
            "policy": self.policy,
            "expert": self.expert,
            "env": self.env,
            "seeds": self.seeds,
            "summary": asdict(self.summary),
            "episodes": [asdict(r) for r in self.records],
        }

    def to_json(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` as JSON to ``path`` (parent folders created); return it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvaluationResult:
        """Rebuild a result from :meth:`to_dict` output (the summary is recomputed).

        Raises:
            ValueError: if a key is missing or an episode record has unknown fields.
        """
        try:
            names = {f.name for f in fields(EpisodeRecord)}
            records = []
            for rec in data["episodes"]:
                unknown = sorted(set(rec) - names)
                if unknown:
                    raise ValueError(f"unknown episode record field(s) {unknown}")
                records.append(EpisodeRecord(**rec))
            return cls(
                policy=data["policy"],
                expert=data["expert"],
                env=data["env"],
                records=tuple(records),
            )
        except KeyError as exc:
            raise ValueError(f"evaluation result is missing the key {exc}") from None
        except TypeError as exc:
            raise ValueError(f"malformed evaluation result: {exc}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> EvaluationResult:
        """Read a result written by :meth:`to_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    # ------------------------------------------------------------------ text
    def table(self, per_episode: bool = False) -> str:
        """A plain-text table of the aggregates (and one row per episode if asked)."""
        s = self.summary
        seeds = self.seeds
        span = (
            f"seeds {seeds[0]}..{seeds[-1]}"
            if seeds == list(range(seeds[0], seeds[0] + len(seeds)))
            else f"seeds {','.join(map(str, seeds))}"
        )
        no_expert = "not computed (no expert)"
        rows = [
            ("success rate (SR)", f"{100 * s.success_rate:.1f} %  ({s.successes}/{s.episodes})"),
            ("beads arrived", f"{100 * s.arrived_fraction:.1f} %  (mean over episodes)"),
            (
                "path increase (PI)",
                no_expert
                if self.expert is None
                else "n/a (no episode where both succeed)"
                if s.path_increase is None
                else f"{100 * s.path_increase:+.2f} %  (mean over {s.path_increase_episodes} "
                "episodes where both succeed)",
            ),
            (
                "accuracy rate (AR)",
                no_expert
                if s.accuracy_rate is None
                else f"{100 * s.accuracy_rate:.1f} %  (over {s.ar_decisions} agent-steps)",
            ),
            (
                "expert success rate",
                no_expert
                if s.expert_success_rate is None
                else f"{100 * s.expert_success_rate:.1f} %",
            ),
            ("makespan", _maybe(s.makespan_mean, "{:.1f} steps  (mean over successes)")),
            ("sum of costs", _maybe(s.sum_of_costs_mean, "{:.1f} cells  (mean over successes)")),
            ("escapes", f"{s.escapes_total}  ({s.escapes_mean:.2f} per episode)"),
            ("collisions", f"{s.collisions_total}  ({s.collisions_mean:.2f} per episode)"),
            (
                "decision time / step",
                "n/a"
                if s.decision_time_median_ms is None
                else f"median {s.decision_time_median_ms:.3f} ms, "
                f"p95 {s.decision_time_p95_ms:.3f} ms  (over {s.steps_total} steps)",
            ),
        ]
        width = max(len(k) for k, _ in rows)
        head = f"policy={self.policy}  expert={self.expert}  episodes={s.episodes} ({span})"
        lines = [head, "-" * len(head)]
        lines += [f"{k:<{width}}  {v}" for k, v in rows]
        if per_episode:
            lines += ["", self._episode_table()]
        return "\n".join(lines)

    def _episode_table(self) -> str:
        cols = ["seed", "ok", "arrived", "esc", "coll", "steps", "makespan", "soc", "PI %", "AR %"]
        body = []
        for r in self.records:
            ar = r.accuracy_rate
            body.append(
                [
                    str(r.seed),
                    "yes" if r.success else "no",
                    f"{r.arrived}/{r.n_agents}",
                    str(r.escapes),
                    str(r.collisions),
                    str(r.steps),
                    str(r.makespan),
                    f"{r.sum_of_costs:.1f}",
                    "-" if r.path_increase is None else f"{100 * r.path_increase:+.2f}",
                    "-" if ar is None else f"{100 * ar:.1f}",
                ]
            )
        widths = [max(len(c), *(len(row[k]) for row in body)) for k, c in enumerate(cols)]
        fmt = "  ".join(f"{{:>{w}}}" for w in widths)
        return "\n".join([fmt.format(*cols)] + [fmt.format(*row) for row in body])


def _maybe(value: float | None, fmt: str) -> str:
    return "n/a (no successful episode)" if value is None else fmt.format(value)


# ---------------------------------------------------------------------- running


def _policy_label(spec: PolicySpec) -> str:
    if isinstance(spec, str):
        return spec
    if isinstance(spec, tuple):
        name, kwargs = spec
        args = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
        return f"{name}({args})" if args else name
    return type(spec).__name__


def _check_policy_spec(spec: Any, what: str) -> None:
    if isinstance(spec, str):
        return
    if isinstance(spec, tuple):
        if len(spec) == 2 and isinstance(spec[0], str) and isinstance(spec[1], Mapping):
            return
        raise TypeError(f"{what}={spec!r} is invalid: a spec tuple must be (name, kwargs dict)")
    if not isinstance(spec, Policy):
        raise TypeError(
            f"{what}={spec!r} is invalid: allowed a Policy (with reset and act), a registered "
            "policy name, or (name, kwargs)"
        )


def _build_policy(spec: PolicySpec) -> Policy:
    if isinstance(spec, str):
        return make_policy(spec)
    if isinstance(spec, tuple):
        return make_policy(spec[0], **dict(spec[1]))
    return spec


def _build_env(spec: EnvSpec) -> Any:
    if isinstance(spec, Mapping):
        import oet_gym

        return oet_gym.parallel_env(**dict(spec))
    env = spec()
    if not (hasattr(env, "reset") and hasattr(env, "step") and hasattr(env, "agents")):
        raise TypeError(f"env_fn returned {env!r}: allowed a PettingZoo ParallelEnv")
    return env


class _Runner:
    """An env, the policy and the expert, built once per process; runs one seed at a time."""

    def __init__(self, policy: PolicySpec, env: EnvSpec, expert: PolicySpec | None) -> None:
        self.env = _build_env(env)
        self.policy = _build_policy(policy)
        self.expert = None if expert is None else _build_policy(expert)
        if self.expert is not None and self.expert is self.policy:
            # one object in both roles would be asked twice per step and drift
            self.expert = copy.deepcopy(self.policy)

    def run(self, seed: int) -> EpisodeRecord:
        expert_m: EpisodeMetrics | None = None
        counts = [0, 0]
        hook: DecisionHook | None = None
        if self.expert is not None:
            expert = self.expert
            expert_m = run_episode(self.env, expert, seed=seed)
            expert.reset(seed=seed)

            def shadow(obs: Any, infos: Any, actions: Mapping[str, int]) -> None:
                wanted = expert.act(obs, infos)
                counts[0] += sum(int(wanted.get(a, -1)) == int(u) for a, u in actions.items())
                counts[1] += len(actions)

            hook = shadow
        m = run_episode(self.env, self.policy, seed=seed, on_decision=hook)
        pi = None
        if expert_m is not None and m.success and expert_m.success and expert_m.sum_of_costs > 0:
            pi = (m.sum_of_costs - expert_m.sum_of_costs) / expert_m.sum_of_costs
        return EpisodeRecord(
            seed=seed,
            n_agents=m.n_agents,
            steps=m.steps,
            success=m.success,
            arrived=m.arrived,
            escapes=m.escapes,
            collisions=m.collisions,
            makespan=m.makespan,
            sum_of_costs=m.sum_of_costs,
            expert_success=None if expert_m is None else expert_m.success,
            expert_makespan=None if expert_m is None else expert_m.makespan,
            expert_sum_of_costs=None if expert_m is None else expert_m.sum_of_costs,
            path_increase=pi,
            ar_agreements=None if expert_m is None else counts[0],
            ar_decisions=None if expert_m is None else counts[1],
            decision_time_median_ms=m.decision_time_ms["median"],
            decision_time_p95_ms=m.decision_time_ms["p95"],
            decision_times_ms=list(m.decision_times_ms),
            policy_stats=_policy_stats(self.policy),
        )

    def close(self) -> None:
        self.env.close()


def _policy_stats(policy: Any) -> dict[str, float] | None:
    stats = getattr(policy, "stats", None)
    return {k: float(v) for k, v in stats().items()} if callable(stats) else None


_WORKER: _Runner | None = None


def _init_worker(policy: PolicySpec, env: EnvSpec, expert: PolicySpec | None) -> None:
    global _WORKER
    _WORKER = _Runner(policy, env, expert)


def _run_in_worker(seed: int) -> EpisodeRecord:
    if _WORKER is None:  # pragma: no cover - the initializer always runs first
        raise RuntimeError("evaluation worker used before its initializer ran")
    return _WORKER.run(seed)


def _resolve_seeds(episodes: int | None, seeds: Sequence[int] | None) -> list[int]:
    if episodes is not None and (
        isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1
    ):
        raise ValueError(f"episodes={episodes!r} is invalid: allowed an integer >= 1")
    if seeds is None:
        return list(range(DEFAULT_EPISODES if episodes is None else int(episodes)))
    if isinstance(seeds, str | bytes) or not isinstance(seeds, Sequence | np.ndarray):
        raise ValueError(f"seeds={seeds!r} is invalid: allowed a sequence of integers >= 0")
    out = []
    for k, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise ValueError(f"seeds[{k}]={s!r} is invalid: allowed an integer >= 0")
        out.append(int(s))
    if not out:
        raise ValueError("seeds=[] is invalid: allowed at least one seed")
    if episodes is not None and int(episodes) != len(out):
        raise ValueError(
            f"episodes={episodes!r} and seeds (of length {len(out)}) disagree: give one of "
            "them, or episodes equal to len(seeds)"
        )
    return out


def _env_label(spec: EnvSpec) -> Any:
    if isinstance(spec, Mapping):
        # tuples become lists, as they would after a JSON round trip
        return json.loads(json.dumps(dict(spec), default=repr))
    return repr(spec)


def evaluate(
    policy: PolicySpec,
    env_fn: EnvSpec,
    episodes: int | None = None,
    seeds: Sequence[int] | None = None,
    expert: PolicySpec | None = None,
    workers: int = 1,
    progress: bool = True,
) -> EvaluationResult:
    """Run ``policy`` on one episode per seed and measure SR, PI, AR and the rest.

    Each episode resets the env with its seed and the policy (and expert) with the same
    seed, so an episode's record depends only on the seed, not on which process ran it or
    what ran before it. With an expert, every seed is played twice: once by the expert
    alone (for PI) and once by the policy, with the expert asked for its actions at every
    step of the policy's rollout on the same ``(observations, infos)`` (for AR); the expert
    never acts in the policy's episode. Decision times measure ``policy.act`` only.

    Args:
        policy: A :class:`~oet_agents.policy.Policy`, a registered name (``"greedy"``) or
            ``(name, kwargs)`` for :func:`~oet_agents.policy.make_policy`. With
            ``workers > 1`` an object is pickled to each worker; names and specs are built
            there.
        env_fn: A config mapping for :func:`oet_gym.parallel_env` (``{"bead_counts":
            (4, 4, 4), "backend": "kinematic"}``) or a zero-argument callable returning a
            PettingZoo ParallelEnv. With ``workers > 1`` it must pickle: a mapping, or a
            module-level function / ``functools.partial`` of one (no lambdas).
        episodes: Number of episodes, with seeds ``0 .. episodes-1``; default
            ``DEFAULT_EPISODES`` (10) when ``seeds`` is not given either. Given together
            with ``seeds`` it must equal ``len(seeds)``.
        seeds: Explicit episode seeds (integers >= 0), evaluated in this order.
        expert: The reference for PI and AR, like ``policy`` (``"cbs"`` once the planners
            are registered). None: PI and AR are not computed (reported as None).
        workers: Worker processes (``spawn`` context: numba threads and ``fork`` do not
            mix). Results equal those of ``workers=1`` except :data:`TIMING_FIELDS`. Scripts
            that use ``workers > 1`` need the ``if __name__ == "__main__":`` guard.
        progress: Show a tqdm progress bar (one tick per episode).

    Returns:
        The per-episode records (in seed order) and their aggregates.

    Raises:
        ValueError: for an unknown policy name, invalid ``episodes``/``seeds``/``workers``,
            a bad env config, or something that must pickle for the workers and does not.
        TypeError: for a ``policy``, ``expert`` or ``env_fn`` of the wrong kind.
    """
    from tqdm import tqdm

    _check_policy_spec(policy, "policy")
    if expert is not None:
        _check_policy_spec(expert, "expert")
    if not (isinstance(env_fn, Mapping) or callable(env_fn)):
        raise TypeError(
            f"env_fn={env_fn!r} is invalid: allowed a config mapping or a zero-argument callable"
        )
    if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
        raise ValueError(f"workers={workers!r} is invalid: allowed an integer >= 1")
    seed_list = _resolve_seeds(episodes, seeds)
    workers = min(int(workers), len(seed_list))

    # Built here in every case: bad names and configs fail now, with their own message.
    runner = _Runner(policy, env_fn, expert)
    label = _policy_label(policy)
    bar = tqdm(total=len(seed_list), desc=f"eval {label}", unit="episode", disable=not progress)
    records: list[EpisodeRecord | None] = [None] * len(seed_list)
    try:
        if workers == 1:
            for k, seed in enumerate(seed_list):
                records[k] = runner.run(seed)
                bar.update(1)
        else:
            specs = (policy, env_fn, expert)
            try:
                pickle.dumps(specs)
            except Exception as exc:
                raise ValueError(
                    f"workers={workers} needs policy, expert and env_fn to pickle ({exc}); pass "
                    "policy names or (name, kwargs) specs and an env config dict"
                ) from exc
            try:
                with ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=specs,
                ) as pool:
                    futures = {pool.submit(_run_in_worker, s): k for k, s in enumerate(seed_list)}
                    for future in as_completed(futures):
                        records[futures[future]] = future.result()
                        bar.update(1)
            except BrokenProcessPool as exc:
                raise RuntimeError(
                    "an evaluation worker process died; a script that calls evaluate(workers>1) "
                    "must guard its top level with `if __name__ == '__main__':` (spawned workers "
                    "re-import the main module)"
                ) from exc
    finally:
        bar.close()
        runner.close()
    done = tuple(r for r in records if r is not None)
    return EvaluationResult(
        policy=label,
        expert=None if expert is None else _policy_label(expert),
        env=_env_label(env_fn),
        records=done,
    )
