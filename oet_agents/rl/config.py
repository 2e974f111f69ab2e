"""The configuration of an RL training run (``oet train-rl``): one frozen dataclass.

Reward shaping and curriculum live here, not in the env: ``rewards`` overrides the env's
:class:`~oet_gym.config.RewardConfig` weights, and ``curriculum`` is a list of
:class:`CurriculumStage` (bead counts, impurities) switched by the timestep count.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ALGOS", "ENVS", "CurriculumStage", "RLTrainConfig"]

#: Algorithms of ``oet train-rl --algo``.
ALGOS = ("ppo", "maskable-ppo", "dqn")
#: Envs of ``oet train-rl --env``: the PettingZoo parallel env with parameter sharing (every
#: bead a sample of one policy) or the single-bead Gymnasium env.
ENVS = ("parallel", "OETSingle-v0")


def _default_env() -> dict[str, Any]:
    # 4 beads of two types (2 × ps10, 2 × ps20) on a 16 × 16 grid, the ideal kinematic world
    return {
        "bead_counts": (2, 0, 2),
        "grid_shape": (16, 16),
        "max_steps": 64,
        "backend": "kinematic",
    }


def _fail(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{name}={value!r} is invalid: allowed {allowed}")


@dataclass(frozen=True)
class CurriculumStage:
    """One stage of the curriculum: the env config changes while ``timesteps < until``.

    Attributes:
        until: The stage lasts until this many (agent-)timesteps have been trained; after
            the last stage the full task (``env_config``) runs to the end.
        bead_counts: Beads per type in this stage (None: the run's ``env`` value). With the
            parallel env it may not exceed the run's counts (the agent set is fixed by them).
        impurity_count: Free debris discs in this stage (None: the run's ``env`` value).
    """

    until: int
    bead_counts: tuple[int, ...] | None = None
    impurity_count: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.until, bool) or not isinstance(self.until, int) or self.until < 0:
            _fail("curriculum[].until", self.until, "an integer >= 0")
        if self.bead_counts is not None:
            object.__setattr__(self, "bead_counts", tuple(self.bead_counts))
        if self.impurity_count is not None and (
            not isinstance(self.impurity_count, int) or self.impurity_count < 0
        ):
            _fail("curriculum[].impurity_count", self.impurity_count, "an integer >= 0")

    def overrides(self, env: Mapping[str, Any]) -> dict[str, Any]:
        """The env config of this stage: ``env`` with this stage's changes."""
        out = dict(env)
        if self.bead_counts is not None:
            out["bead_counts"] = self.bead_counts
        if self.impurity_count is not None:
            out["disturbances"] = {
                **dict(out.get("disturbances") or {}),
                "impurity_count": self.impurity_count,
            }
        return out


@dataclass(frozen=True)
class RLTrainConfig:
    """Everything an ``oet train-rl`` run depends on (saved as ``train_config.json``).

    Attributes:
        algo: ``"ppo"``, ``"maskable-ppo"`` (sb3-contrib, with the env's action mask) or
            ``"dqn"``.
        env: ``"parallel"`` (the PettingZoo env, one shared policy, every bead a sample) or
            ``"OETSingle-v0"`` (one bead among still obstacles).
        timesteps: Total training timesteps (agent-steps for the parallel env).
        out: Output folder (checkpoints, exported policies, logs).
        env_config: :class:`~oet_gym.config.OETConfig` fields of the task (default: 4 beads
            of two types, 16 × 16, 64 steps, kinematic).
        rewards: Reward shaping: :class:`~oet_gym.config.RewardConfig` fields
            (``step_cost``, ``progress``, ``arrival``, ``failure``) overriding the env's.
        curriculum: Stages of bead counts / impurities, in order of ``until``.
        n_envs: Env copies stepped together (the parallel env gives beads × copies samples
            per step).
        seed: Seed of the model and of the envs' first reset.
        learning_rate: Adam learning rate.
        n_steps: PPO: steps per env copy per rollout.
        batch_size: Minibatch size (PPO) or replay batch (DQN).
        n_epochs: PPO epochs per rollout.
        gamma: Discount.
        gae_lambda: PPO GAE λ.
        ent_coef: PPO entropy bonus.
        clip_range: PPO clip range.
        net_arch: Hidden layer sizes of the MLP (policy and value / Q network).
        buffer_size: DQN replay buffer.
        learning_starts: DQN steps before learning.
        exploration_fraction: DQN fraction of training over which ε decays.
        exploration_final_eps: DQN final ε.
        target_update_interval: DQN steps between target-network updates.
        train_freq: DQN env steps between gradient steps.
        checkpoint_every: Timesteps between checkpoints (``last.zip``, ``policy.pt``).
        eval_episodes: Episodes of the full task (``env_config``) evaluated by rollout at
            each checkpoint (0: none); the best goes to ``best_policy.pt``.
        eval_seed: First seed of the evaluation episodes.
        torch_threads: ``torch.set_num_threads`` for the run.
        progress: Print a progress line at each checkpoint.
    """

    algo: str = "ppo"
    env: str = "parallel"
    timesteps: int = 100_000
    out: str = "runs/rl"
    env_config: dict[str, Any] = field(default_factory=_default_env)
    rewards: dict[str, float] = field(default_factory=dict)
    curriculum: tuple[CurriculumStage, ...] = ()
    n_envs: int = 4
    seed: int = 0
    learning_rate: float = 3e-4
    n_steps: int = 128
    batch_size: int = 256
    n_epochs: int = 4
    gamma: float = 0.98
    gae_lambda: float = 0.95
    ent_coef: float = 0.01
    clip_range: float = 0.2
    net_arch: tuple[int, ...] = (256, 256)
    buffer_size: int = 100_000
    learning_starts: int = 1000
    exploration_fraction: float = 0.3
    exploration_final_eps: float = 0.05
    target_update_interval: int = 1000
    train_freq: int = 4
    checkpoint_every: int = 20_000
    eval_episodes: int = 0
    eval_seed: int = 10_000
    torch_threads: int = 1
    progress: bool = True

    def __post_init__(self) -> None:  # noqa: C901 - one check per field
        if self.algo not in ALGOS:
            _fail("algo", self.algo, f"one of {list(ALGOS)}")
        if self.env not in ENVS:
            _fail("env", self.env, f"one of {list(ENVS)}")
        for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "buffer_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                _fail(name, value, "an integer >= 1")
        for name in ("checkpoint_every", "torch_threads", "target_update_interval", "train_freq"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                _fail(name, value, "an integer >= 1")
        for name in ("learning_starts", "eval_episodes", "eval_seed", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                _fail(name, value, "an integer >= 0")
        for name in ("gamma", "gae_lambda", "exploration_fraction", "exploration_final_eps"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                _fail(name, value, "a number in [0, 1]")
        if not self.learning_rate > 0:
            _fail("learning_rate", self.learning_rate, "a number > 0")
        if not isinstance(self.env_config, Mapping):
            _fail("env_config", self.env_config, "a mapping of OETConfig fields")
        if not isinstance(self.rewards, Mapping):
            _fail("rewards", self.rewards, "a mapping of RewardConfig fields")
        # JSON-plain copies (tuples as lists): equal to the config read back from its file
        object.__setattr__(self, "env_config", json.loads(json.dumps(dict(self.env_config))))
        object.__setattr__(self, "rewards", json.loads(json.dumps(dict(self.rewards))))
        stages = tuple(
            s if isinstance(s, CurriculumStage) else CurriculumStage(**dict(s))
            for s in self.curriculum
        )
        object.__setattr__(self, "curriculum", stages)
        if any(a.until > b.until for a, b in itertools.pairwise(stages)):
            _fail("curriculum", [s.until for s in stages], "stages in increasing order of until")
        object.__setattr__(self, "net_arch", tuple(int(n) for n in self.net_arch))
        if not self.net_arch or min(self.net_arch) < 1:
            _fail("net_arch", self.net_arch, "a non-empty list of layer sizes >= 1")
        if self.algo == "dqn" and self.env == "parallel" and self.curriculum:
            _fail("curriculum", "...", "no curriculum with dqn on the parallel env")
        # the env config (with the reward shaping and every stage) must be valid now
        import oet_gym

        for cfg in (self.task_config(), *(self.task_config(s) for s in stages)):
            oet_gym.make_config(**cfg)
        if self.env == "parallel":
            full = self.task_config().get("bead_counts")
            for s in stages:
                if (
                    s.bead_counts is not None
                    and full is not None
                    and (
                        len(s.bead_counts) != len(full)
                        or any(a > b for a, b in zip(s.bead_counts, full, strict=False))
                    )
                ):
                    _fail(
                        "curriculum[].bead_counts",
                        s.bead_counts,
                        f"counts <= env_config bead_counts {tuple(full)} (the fixed agent set)",
                    )

    def task_config(self, stage: CurriculumStage | None = None) -> dict[str, Any]:
        """The env config of the full task (or of ``stage``), with the reward shaping."""
        cfg = dict(self.env_config)
        if self.rewards:
            cfg["rewards"] = {**dict(cfg.get("rewards") or {}), **dict(self.rewards)}
        return cfg if stage is None else stage.overrides(cfg)

    def stage_at(self, timesteps: int) -> CurriculumStage | None:
        """The curriculum stage in force after ``timesteps`` (None: the full task)."""
        for s in self.curriculum:
            if timesteps < s.until:
                return s
        return None

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples as lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RLTrainConfig:
        """Build from :meth:`to_dict` output or a JSON file's object.

        Raises:
            ValueError: on an unknown key or an invalid value.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown train-rl config key(s) {unknown}: allowed {sorted(names)}")
        kwargs = dict(data)
        if "curriculum" in kwargs:
            kwargs["curriculum"] = tuple(
                CurriculumStage(**dict(s)) if isinstance(s, Mapping) else s
                for s in kwargs["curriculum"]
            )
        if "net_arch" in kwargs:
            kwargs["net_arch"] = tuple(kwargs["net_arch"])
        return cls(**kwargs)

    @classmethod
    def from_json(cls, path: str | Path) -> RLTrainConfig:
        """Read a config written by :meth:`to_dict` (``train_config.json``)."""
        return cls.from_dict(json.loads(Path(path).read_text()))
