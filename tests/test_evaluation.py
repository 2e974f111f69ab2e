import functools
import json
import math

import numpy as np
import pytest

import oet_gym
from oet_agents import EvaluationResult, GreedyPolicy, evaluate
from oet_agents.evaluation import TIMING_FIELDS
from oet_agents.policy import BasePolicy
from oet_gym.actions import ACTION_DELTAS
from oet_gym.cli import main as cli_main
from tests.conftest import SMALL

TINY = dict(bead_counts=(1, 1, 1), grid_shape=(16, 16), max_steps=30, backend="kinematic")


def _centre(row, col, cell=10.0):
    return ((col + 0.5) * cell, (row + 0.5) * cell)


# One ps10 bead at cell (2, 2) with its goal at (2, 10): a straight run of 8 cells.
LINE = dict(
    bead_counts=(1, 0, 0),
    grid_shape=(16, 16),
    max_steps=20,
    backend="kinematic",
    goal_assignment="off",
    starts_um=(_centre(2, 2),),
    goals_um=(_centre(2, 10),),
)
DOWN = next(a for a, d in enumerate(ACTION_DELTAS) if tuple(d) == (1, 0))


class StopPolicy(BasePolicy):
    """Never moves."""

    def _act(self, snapshot, agents, masks):
        return {a: 0 for a in agents}


class DetourPolicy(GreedyPolicy):
    """One step DOWN first, then greedy."""

    def _act(self, snapshot, agents, masks):
        if snapshot.step == 0:
            return {a: DOWN for a in agents}
        return super()._act(snapshot, agents, masks)


def _run(policy, env=LINE, **kw):
    kw.setdefault("progress", False)
    return evaluate(policy, env, **kw)


# ---------------------------------------------------------------------- metrics


def test_expert_against_itself_has_ar_one_and_pi_zero():
    result = _run("greedy", SMALL, episodes=3, expert="greedy")
    s = result.summary
    assert s.accuracy_rate == 1.0
    assert s.ar_decisions == sum(r.ar_decisions for r in result.records) > 0
    assert all(r.ar_agreements == r.ar_decisions for r in result.records)
    for r in result.records:
        # same seed, same decisions: the expert's rollout is the policy's
        assert r.expert_success == r.success and r.expert_sum_of_costs == r.sum_of_costs
        assert r.path_increase == (0.0 if r.success else None)
    if s.successes:
        assert s.path_increase == 0.0 and s.path_increase_episodes == s.successes


def test_same_object_as_policy_and_expert_is_not_asked_twice():
    policy = GreedyPolicy()
    result = _run(policy, SMALL, episodes=2, expert=policy)
    assert result.summary.accuracy_rate == 1.0


def test_stop_policy_fails_and_disagrees_with_a_moving_expert():
    result = _run(StopPolicy(), LINE, episodes=2, expert="greedy")
    s = result.summary
    assert s.success_rate == 0.0 and s.successes == 0
    assert s.expert_success_rate == 1.0
    assert s.path_increase is None and s.path_increase_episodes == 0
    assert s.path_increase_quartiles is None
    assert s.accuracy_rate == 0.0  # greedy always moves RIGHT on the line
    assert s.ar_decisions == 2 * LINE["max_steps"]
    assert s.makespan_mean is None and s.sum_of_costs_mean is None
    for r in result.records:
        assert r.steps == LINE["max_steps"] and r.sum_of_costs == 0.0 and r.arrived == 0


def test_path_increase_and_accuracy_on_a_crafted_detour():
    result = _run(DetourPolicy(), LINE, seeds=[0], expert="greedy")
    (r,) = result.records
    # expert: 8 cells RIGHT; detour: DOWN, UP_RIGHT, then 7 RIGHT
    assert r.expert_success and r.expert_sum_of_costs == pytest.approx(8.0)
    assert r.success and r.steps == 9 and r.sum_of_costs == pytest.approx(8.0 + math.sqrt(2))
    assert r.path_increase == pytest.approx(math.sqrt(2) / 8)
    assert result.summary.path_increase == pytest.approx(r.path_increase)
    # only the first step differs from what greedy would do on the same observation
    assert (r.ar_agreements, r.ar_decisions) == (8, 9)
    assert r.makespan == 9 and r.expert_makespan == 8


def test_path_increase_quartiles_are_those_of_the_episodes_with_one():
    from dataclasses import replace

    from oet_agents.evaluation import EvaluationSummary

    result = _run("greedy", SMALL, episodes=4, expert="greedy")
    values = [0.3, None, 0.0, 0.1]
    records = [replace(r, path_increase=v) for r, v in zip(result.records, values, strict=True)]
    s = EvaluationSummary.of(records)
    assert s.path_increase == pytest.approx(0.4 / 3) and s.path_increase_episodes == 3
    assert s.path_increase_quartiles == pytest.approx((0.05, 0.1, 0.2))


def test_no_expert_reports_none():
    result = _run("greedy", SMALL, episodes=2)
    s = result.summary
    assert result.expert is None
    assert s.path_increase is None and s.accuracy_rate is None and s.ar_decisions is None
    assert s.expert_success_rate is None
    for r in result.records:
        assert r.path_increase is None and r.ar_agreements is None and r.expert_success is None
    assert "not computed" in result.table()


def test_aggregates_match_records():
    result = _run("random", SMALL, seeds=[4, 1, 7], expert="greedy")
    s = result.summary
    recs = result.records
    assert result.seeds == [4, 1, 7]
    assert s.episodes == 3 and s.successes == sum(r.success for r in recs)
    assert s.escapes_total == sum(r.escapes for r in recs)
    assert s.collisions_total == sum(r.collisions for r in recs)
    assert s.accuracy_rate == pytest.approx(
        sum(r.ar_agreements for r in recs) / sum(r.ar_decisions for r in recs)
    )
    times = [t for r in recs for t in r.decision_times_ms]
    assert len(times) == s.steps_total == sum(r.steps for r in recs)
    assert s.decision_time_median_ms == pytest.approx(np.median(times))
    assert s.decision_time_p95_ms == pytest.approx(np.percentile(times, 95))


def test_episodes_gives_seeds_from_zero():
    result = _run("greedy", TINY, episodes=3)
    assert result.seeds == [0, 1, 2]


def test_env_factory_callable():
    result = _run("greedy", functools.partial(oet_gym.parallel_env, **TINY), episodes=2)
    from_dict = _run("greedy", TINY, episodes=2)
    assert [r.without_timing() for r in result.records] == [
        r.without_timing() for r in from_dict.records
    ]
    assert result.env.startswith("functools.partial")


def test_policy_spec_with_kwargs():
    result = _run(("greedy", {"jitter": 0.0}), TINY, episodes=2)
    assert result.policy == "greedy(jitter=0.0)"


# ---------------------------------------------------------------------- workers


def test_parallel_equals_serial_except_timing():
    kw = dict(seeds=[3, 0, 5, 2], expert="greedy")
    serial = _run("random", SMALL, workers=1, **kw)
    parallel = _run("random", SMALL, workers=2, **kw)
    assert parallel.seeds == serial.seeds == [3, 0, 5, 2]
    for a, b in zip(serial.records, parallel.records, strict=True):
        assert a.without_timing() == b.without_timing()
    sa, sb = serial.to_dict()["summary"], parallel.to_dict()["summary"]
    for key in ("decision_time_median_ms", "decision_time_p95_ms"):
        sa.pop(key), sb.pop(key)
    assert sa == sb
    assert set(TIMING_FIELDS) <= set(serial.to_dict()["episodes"][0])


def test_workers_need_picklable_inputs():
    with pytest.raises(ValueError, match="pickle"):
        _run("greedy", lambda: oet_gym.parallel_env(**TINY), episodes=2, workers=2)


# ---------------------------------------------------------------------- I/O


def test_json_round_trip(tmp_path):
    result = _run("greedy", SMALL, episodes=2, expert="greedy")
    path = result.to_json(tmp_path / "sub" / "eval.json")
    data = json.loads(path.read_text())
    assert data["policy"] == "greedy" and data["expert"] == "greedy"
    assert data["env"]["bead_counts"] == [2, 2, 2]
    assert data["summary"]["accuracy_rate"] == 1.0
    assert len(data["episodes"]) == 2
    back = EvaluationResult.from_json(path)
    assert back == result
    assert back.to_dict() == result.to_dict()


def test_table_names_every_metric():
    text = _run("greedy", TINY, episodes=2, expert="greedy").table(per_episode=True)
    for word in ("SR", "PI", "AR", "makespan", "sum of costs", "escapes", "collisions", "p95"):
        assert word in text
    assert "seed" in text.splitlines()[-3]


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(policy="no-such-policy"), "unknown policy"),
        (dict(expert="no-such-expert"), "unknown policy"),
        (dict(episodes=0), "episodes=0"),
        (dict(episodes=-2), "episodes=-2"),
        (dict(episodes=2, seeds=[1, 2, 3]), "disagree"),
        (dict(seeds=[]), "at least one seed"),
        (dict(seeds=[1, -1]), r"seeds\[1\]"),
        (dict(seeds=[1.5]), r"seeds\[0\]"),
        (dict(workers=0), "workers=0"),
        (dict(env={"bead_counts": (1, 1)}), "bead_counts"),
        (dict(env={"no_such_key": 1}), "unknown config key"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    policy = kwargs.pop("policy", "greedy")
    env = kwargs.pop("env", TINY)
    with pytest.raises(ValueError, match=match):
        evaluate(policy, env, progress=False, **kwargs)


def test_consistent_episodes_and_seeds_are_fine():
    assert _run("greedy", TINY, episodes=2, seeds=[5, 6]).seeds == [5, 6]


@pytest.mark.parametrize(
    "policy, env",
    [(42, TINY), (("greedy",), TINY), ("greedy", 42)],
)
def test_wrong_kinds_raise_type_error(policy, env):
    with pytest.raises(TypeError):
        evaluate(policy, env, episodes=1, progress=False)


# ---------------------------------------------------------------------- CLI


def test_cli_eval_writes_json(tmp_path, capsys):
    out = tmp_path / "results.json"
    rc = cli_main(
        [
            "eval",
            "--policy",
            "greedy",
            "--expert",
            "greedy",
            "--seeds",
            "1,2",
            "--beads",
            "1,1,1",
            "--grid",
            "16,16",
            "--backend",
            "kinematic",
            "--max-steps",
            "30",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "success rate (SR)" in text and "accuracy rate (AR)" in text and str(out) in text
    data = json.loads(out.read_text())
    assert data["seeds"] == [1, 2] and data["summary"]["accuracy_rate"] == 1.0
    assert data["env"] == {
        "bead_counts": [1, 1, 1],
        "grid_shape": [16, 16],
        "max_steps": 30,
        "backend": "kinematic",
    }


def test_cli_eval_without_expert_and_with_episodes(tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["eval", "--policy", "random", "--episodes", "2", "--beads", "1,1,1", "--quiet"]
    assert cli_main([*args, "--backend", "kinematic", "--pattern", "ring", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["expert"] is None and data["summary"]["path_increase"] is None
    assert "not computed" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, option",
    [
        (["--policy", "nope"], "--policy"),
        (["--policy", "greedy", "--expert", "nope"], "--expert"),
        (["--policy", "greedy", "--episodes", "0"], "--episodes"),
        (["--policy", "greedy", "--episodes", "2", "--seeds", "1,2"], "--seeds"),
        (["--policy", "greedy", "--seeds", "a,b"], "--seeds"),
        (["--policy", "greedy", "--workers", "0"], "--workers"),
        (["--policy", "greedy", "--beads", "1,1"], "--beads"),
        (["--policy", "greedy", "--beads", "1,x,1"], "--beads"),
        (["--policy", "greedy", "--backend", "magic"], "--backend"),
        (["--policy", "greedy", "--pattern", "nope"], "--pattern"),
        (["--policy", "greedy", "--grid", "2,2"], "--grid"),
        ([], "--policy"),
    ],
)
def test_cli_eval_bad_arguments_name_the_argument(args, option, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["eval", *args, "--quiet", "--out", ""])
    assert exc.value.code == 2
    assert option in capsys.readouterr().err


def test_cli_eval_help(capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["eval", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "--expert" in text and "cbs" in text
