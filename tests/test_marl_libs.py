"""Third-party MARL libraries on the env, unchanged: the examples run a training iteration.

Each test runs when its library is installed (extras ``torchrl``, ``rllib``, ``tianshou``;
none is in ``[test]``) and is skipped with the reason otherwise.
"""

import importlib.util
import math
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "marl"


def load_example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rllib_missing():
    try:
        import ray.rllib  # noqa: F401
    except ImportError as exc:
        return (
            f"RLlib not importable ({exc}); ray[rllib]==2.61.0 pins gymnasium==1.2.2, so the "
            "[rllib] extra installs RLlib's other dependencies next to gymnasium 1.4"
        )
    return None


def test_torchrl_example_runs():
    pytest.importorskip("torchrl", reason="needs the [torchrl] extra (torchrl, tensordict)")
    example = load_example("torchrl_pettingzoo")
    returns = example.main(iterations=2)
    assert len(returns) == 2 and all(math.isfinite(r) for r in returns)


def test_torchrl_wrapper_masks_finished_agents_and_actions():
    pytest.importorskip("torchrl", reason="needs the [torchrl] extra (torchrl, tensordict)")
    example = load_example("torchrl_pettingzoo")
    env = example.make_env(seed=1)
    td = env.rollout(100, auto_reset=True)  # random actions drawn from the masked spec
    assert set(env.group_map) == {"ps10", "ps20"}
    masks = td["ps10", "mask"]
    assert td["next", "done"][-1].all()
    assert (td["ps10", "action_mask"][..., 0]).all()  # STOP always allowed
    chosen = td["ps10", "action"]
    allowed = td["ps10", "action_mask"].gather(-1, chosen.unsqueeze(-1)).squeeze(-1)
    assert allowed[masks].all()  # live agents only ever took allowed actions
    env.close()


def test_rllib_example_runs():
    reason = rllib_missing()
    if reason:
        pytest.skip(reason)
    example = load_example("rllib_pettingzoo")
    returns = example.main(iterations=1)
    assert len(returns) == 1


def test_rllib_wrapper_all_flags():
    reason = rllib_missing()
    if reason:
        pytest.skip(reason)
    import numpy as np

    example = load_example("rllib_pettingzoo")
    env = example.env_creator()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, _rew, term, trunc, _ = env.step(actions)
        if term["__all__"] or trunc["__all__"]:
            break
    else:
        pytest.fail("the episode never ended for RLlib")


TIANSHOU_REASON = (
    "needs the [tianshou] extra (tianshou 0.5.1: tianshou >= 1.0 cannot be installed with "
    "gymnasium 1.4 / filelock 4, see docs/rl.md)"
)


def test_tianshou_wrapper_reads_the_mask_and_drops_finished_beads():
    pytest.importorskip("tianshou", reason=TIANSHOU_REASON)
    import numpy as np

    example = load_example("tianshou_pettingzoo")
    env = example.make_env()
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(400):
        assert obs["mask"][0] and len(obs["mask"]) == 9
        seen.add(obs["agent_id"])
        obs, _, term, trunc, _ = env.step(int(rng.choice(np.flatnonzero(obs["mask"]))))
        if term or trunc:
            break
    assert seen == {"ps10_0", "ps10_1", "ps20_0", "ps20_1"}


def test_tianshou_example_runs():
    pytest.importorskip("tianshou", reason=TIANSHOU_REASON)
    example = load_example("tianshou_pettingzoo")
    returns = example.main(iterations=1)
    assert len(returns) == 1
