"""``oet train-rl``: PPO / MaskablePPO / DQN on the OET envs, with checkpoints and resume.

Reads top to bottom: the config (:class:`~oet_agents.rl.config.RLTrainConfig`), setup
(env, model, or the checkpoint to resume), then the training loop in chunks of
``checkpoint_every`` timesteps, each ending with a checkpoint, an optional evaluation by
rollout and a progress line.

Files in ``out``:

- ``train_config.json``: the run's config (resume refuses a different one);
- ``last.zip``: SB3's own checkpoint (weights, optimizer, timestep count) for resuming;
- ``policy.pt``: the latest policy exported for :func:`oet_agents.make_policy`;
- ``best_policy.pt``: the policy with the best evaluation success rate (``eval_episodes``);
- ``progress.jsonl``: one JSON line per checkpoint (timesteps, stage, rollout statistics,
  evaluation, wall time).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from oet_agents.rl.config import RLTrainConfig
from oet_agents.rl.envs import make_vec_env, stage_label
from oet_agents.rl.policy import SB3Policy

__all__ = ["RLTrainError", "RLTrainResult", "train_rl"]

#: Config fields that may change on resume (the run's length, logging, evaluation size).
_RESUMABLE = {"timesteps", "progress", "checkpoint_every", "eval_episodes", "torch_threads"}


class RLTrainError(RuntimeError):
    """A run that cannot start or resume (message says why)."""


@dataclass
class RLTrainResult:
    """What :func:`train_rl` did.

    Attributes:
        out: The output folder.
        timesteps: Timesteps trained in total (over resumes).
        history: The ``progress.jsonl`` records of this call.
        best_success: Best evaluation success rate seen (None: no evaluation).
    """

    out: Path
    timesteps: int
    history: list[dict[str, Any]] = field(default_factory=list)
    best_success: float | None = None


def _algo_class(algo: str) -> Any:
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if algo == "maskable-ppo":
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    from stable_baselines3 import DQN

    return DQN


def _new_model(config: RLTrainConfig, env: Any) -> Any:
    arch = list(config.net_arch)
    common = {"learning_rate": config.learning_rate, "gamma": config.gamma, "seed": config.seed}
    if config.algo == "dqn":
        return _algo_class("dqn")(
            "MlpPolicy",
            env,
            buffer_size=config.buffer_size,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            exploration_fraction=config.exploration_fraction,
            exploration_final_eps=config.exploration_final_eps,
            target_update_interval=config.target_update_interval,
            train_freq=config.train_freq,
            policy_kwargs={"net_arch": arch},
            verbose=0,
            **common,
        )
    return _algo_class(config.algo)(
        "MlpPolicy",
        env,
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        gae_lambda=config.gae_lambda,
        ent_coef=config.ent_coef,
        clip_range=config.clip_range,
        policy_kwargs={"net_arch": {"pi": arch, "vf": arch}},
        verbose=0,
        **common,
    )


def export_policy(model: Any, config: RLTrainConfig) -> SB3Policy:
    """The :class:`SB3Policy` of ``model`` (for saving and evaluation)."""
    import oet_gym

    task = oet_gym.make_config(**config.task_config())
    return SB3Policy.from_model(
        model,
        config.algo,
        grid_shape=task.grid_shape,
        n_types=task.n_types,
        net_arch=config.net_arch,
    )


def _rollout_stats(model: Any) -> dict[str, Any]:
    buf = list(getattr(model, "ep_info_buffer", None) or [])
    success = list(getattr(model, "ep_success_buffer", None) or [])
    stats: dict[str, Any] = {}
    if buf:
        stats["ep_rew_mean"] = float(np.mean([e["r"] for e in buf]))
        stats["ep_len_mean"] = float(np.mean([e["l"] for e in buf]))
    if success:
        stats["success_rate"] = float(np.mean(success))
    return stats


def _evaluate(policy: SB3Policy, config: RLTrainConfig) -> dict[str, Any]:
    from oet_agents.evaluation import evaluate

    seeds = list(range(config.eval_seed, config.eval_seed + config.eval_episodes))
    result = evaluate(policy, config.task_config(), seeds=seeds, progress=False)
    s = result.summary
    return {"eval_success_rate": s.success_rate, "eval_arrived": s.arrived_fraction}


def _check_resume(out: Path, config: RLTrainConfig) -> None:
    saved_path = out / "train_config.json"
    if not (out / "last.zip").is_file() or not saved_path.is_file():
        raise RLTrainError(f"nothing to resume in {out} (no last.zip / train_config.json)")
    saved = json.loads(saved_path.read_text())
    now = config.to_dict()
    changed = sorted(k for k in now if k not in _RESUMABLE and saved.get(k) != now[k])
    if changed:
        raise RLTrainError(
            f"resume with other options than the run in {out}: {changed} differ "
            f"(only {sorted(_RESUMABLE)} may change)"
        )


def train_rl(config: RLTrainConfig, *, resume: bool = False) -> RLTrainResult:
    """Train ``config.algo`` on ``config.env`` for ``config.timesteps`` timesteps in total.

    Raises:
        RLTrainError: when ``resume`` finds no run or a run with other options, or when
            ``out`` already holds a run and ``resume`` is False.
    """
    # ------------------------------------------------------------ setup
    torch.set_num_threads(config.torch_threads)
    out = Path(config.out)
    if resume:
        _check_resume(out, config)
    elif (out / "last.zip").exists():
        raise RLTrainError(f"{out} already holds a run: pass --resume or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")

    cls = _algo_class(config.algo)
    if resume:
        model = cls.load(out / "last.zip", device="cpu")
        env = _monitored(make_vec_env(config, start_timesteps=model.num_timesteps), config)
        model.set_env(env)
    else:
        env = _monitored(make_vec_env(config), config)
        model = _new_model(config, env)
    result = RLTrainResult(out=out, timesteps=int(model.num_timesteps))
    best = _best_so_far(out)
    result.best_success = best
    started = time.perf_counter()

    # ------------------------------------------------------------ training loop
    while model.num_timesteps < config.timesteps:
        chunk = min(config.checkpoint_every, config.timesteps - model.num_timesteps)
        model.learn(total_timesteps=chunk, reset_num_timesteps=False, progress_bar=False)
        # -------------------------------------------------------- checkpoint
        model.save(out / "last.zip")
        policy = export_policy(model, config)
        policy.save(out / "policy.pt")
        record: dict[str, Any] = {
            "timesteps": int(model.num_timesteps),
            "stage": stage_label(config.stage_at(int(model.num_timesteps))),
            "wall_s": round(time.perf_counter() - started, 1),
            **_rollout_stats(model),
        }
        # -------------------------------------------------------- evaluation
        if config.eval_episodes:
            record.update(_evaluate(policy, config))
            if best is None or record["eval_success_rate"] > best:
                best = record["eval_success_rate"]
                policy.save(out / "best_policy.pt")
                (out / "best.json").write_text(json.dumps(record) + "\n")
        with (out / "progress.jsonl").open("a") as fh:
            fh.write(json.dumps(record) + "\n")
        result.history.append(record)
        if config.progress:
            print(_progress_line(record, config), flush=True)
    env.close()
    result.timesteps = int(model.num_timesteps)
    result.best_success = best
    return result


def _monitored(env: Any, config: RLTrainConfig) -> Any:
    if config.env != "parallel":
        return env  # the single env's copies carry their own Monitor
    from stable_baselines3.common.vec_env import VecMonitor

    return VecMonitor(env)


def _best_so_far(out: Path) -> float | None:
    path = out / "best.json"
    if not path.is_file():
        return None
    return float(json.loads(path.read_text())["eval_success_rate"])


def _progress_line(record: dict[str, Any], config: RLTrainConfig) -> str:
    parts = [f"[{config.algo} {config.env}] {record['timesteps']:>9d}/{config.timesteps} steps"]
    parts.append(f"{record['wall_s']:.0f} s")
    parts.append(record["stage"])
    if "ep_rew_mean" in record:
        parts.append(f"ep_rew {record['ep_rew_mean']:+.3f}")
    if "success_rate" in record:
        parts.append(f"rollout success {record['success_rate']:.2f}")
    if "eval_success_rate" in record:
        parts.append(
            f"eval SR {record['eval_success_rate']:.2f} (arrived {record['eval_arrived']:.2f})"
        )
    return "  ".join(parts)
