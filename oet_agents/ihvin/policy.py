"""A minimal greedy policy around an :class:`~oet_agents.ihvin.model.IHVINGAT` model.

``IHVINGATPolicy(model).act(observations, infos)`` runs one forward pass over the active
beads of the step (the same nodes as a training sample: beads the snapshot marks active)
and picks, per bead, the most likely action among those its action mask allows
(``decode="argmax"``, the paper's raw policy), draws it from the model's masked softmax
(``decode="sample"``, the same raw policy made stochastic), or a joint move that keeps the safe
distances between moving beads, built from the same logits bead by bead
(``decode="safe"``, :func:`oet_agents.ihvin.decode.safe_decode`; no expert involved).
Beads that are no longer active (the parallel env hands over their final observation) get
STOP.
"""

from __future__ import annotations

import functools
import inspect
import json
import os
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from oet_agents.ihvin.inputs import inputs_from_env
from oet_agents.ihvin.model import IHVINGAT
from oet_agents.policy import snapshot_of
from oet_gym.actions import delta_to_action
from oet_gym.types import AgentID

__all__ = [
    "GUIDED",
    "SAMPLED",
    "SAMPLED_SHIELDED",
    "SHIPPED",
    "SHIPPED_SAMPLED",
    "IHVINGATPolicy",
    "make_ihvin_gat",
    "shipped_checkpoint",
    "shipped_model_card",
]

_ACTIVE = 0

#: The decodings :class:`IHVINGATPolicy` offers.
DECODES = ("argmax", "sample", "safe")
#: The safe decoding's options of ``make_policy("ihvin-gat-guided")``: the model's logits
#: plus twice the static shortest-path scores, a two-cell yield, arrivals that cost half
#: the path they add to the other beads, beads stalled for 12 steps that follow the same
#: scores with their yield and half a cell of noise (and arrive without waiting for the
#: others), and beads in a stalled bead's way that give way to a siding for up to 15
#: steps (chosen on validation seeds 20000-20239, docs/ihvin_gat.md).
GUIDED: dict[str, float | bool | int] = {
    "path_prior": 2.0,
    "yield_cost": 2.0,
    "arrival_cost": 0.5,
    "stall_patience": 12,
    "stall_yield": True,
    "stall_noise": 0.5,
    "give_way": 15,
}

#: The options of ``make_policy("ihvin-gat-sampled")``: every bead draws its move from its
#: masked softmax, among the moves at least 5 % likely (the rare draws that lost beads are
#: cut; chosen on validation seeds 20000-20039, docs/ihvin_gat.md, *Cutting the unlikely
#: moves*), and an arrival that would wall another bead off from its goals is drawn again
#: without it (``hold_sealing``; docs/ihvin_gat.md, *Arrivals that seal a goal off*); such
#: a bead steps off the other bead's way for up to 20 steps (``make_way``), and the path
#: features see the whole workspace (``workspace_paths``; docs/ihvin_gat.md, *Making way*);
#: the bead made way for then takes its static path (``let_pass``), and the beads in the
#: way of a bead stalled for 7 steps make way for it too (``unblock``; docs/ihvin_gat.md,
#: *Letting the other bead pass*; 7 since *Sidings on the way*); the draws keep the beads
#: r_s apart (``safe_draws``) and
#: a bead leaves its shortest static paths only when stuck for 8 steps (``detour_after``;
#: docs/ihvin_gat.md, *Waiting instead of detouring*); an arrival that would make another
#: bead's static path 4 cells longer or more waits and makes way for it (``yield_arrivals``;
#: docs/ihvin_gat.md, *Arrivals that wait for the bead they would lengthen*); and a stuck
#: bead's detours keep to a shortest way round the standing beads (``detour_routes``;
#: docs/ihvin_gat.md, *Detours along a way round*); a bead that makes way steps aside
#: toward its own goal (``siding_goal`` 0.5; docs/ihvin_gat.md, *Sidings on the way*).
SAMPLED: dict[str, str | float | bool | int] = {"decode": "sample", "min_prob": 0.05,
                                                "hold_sealing": True, "make_way": 20,
                                                "let_pass": True, "unblock": 7,
                                                "workspace_paths": True, "safe_draws": True,
                                                "detour_after": 8,
                                                "yield_arrivals": 4,
                                                "detour_routes": True,
                                                "siding_goal": 0.5}  # fmt: skip

#: The options of ``make_policy("ihvin-gat-sampled-shielded")``: :data:`SAMPLED` with
#: ``unblock`` 20, the setting its Table II rows were measured with (behind the shield the
#: expert takes over a bead that has stalled for 10 steps, ``patience``).
SAMPLED_SHIELDED: dict[str, str | float | bool | int] = {**SAMPLED, "unblock": 20}

#: File name (in ``oet_agents/checkpoints/``) of the checkpoint that ships with the package:
#: trained on the expert's actions, for the argmax, safe and guided decodings and the shield.
SHIPPED = "ihvin-gat-18.pt"
#: The second shipped checkpoint: the first fine-tuned with the joint-conflict loss on the
#: states of its own sampled policy, with the static map and the path features, for
#: ``decode="sample"`` (``make_policy("ihvin-gat-sampled")``; docs/ihvin_gat.md, *The
#: sampled raw policy*).
SHIPPED_SAMPLED = "ihvin-gat-18-sampled.pt"


def shipped_checkpoint(name: str = SHIPPED) -> Path:
    """Path of an IHVIN-GAT checkpoint shipped inside the package (trained on 18 beads).

    ``name``: :data:`SHIPPED` (default) or :data:`SHIPPED_SAMPLED`. Its model card (data,
    commands, wall time, metrics) is :func:`shipped_model_card`.

    Raises:
        FileNotFoundError: if the installed package lacks the file.
    """
    path = Path(__file__).resolve().parents[1] / "checkpoints" / name
    if not path.is_file():
        raise FileNotFoundError(f"the shipped checkpoint {path} is missing from the install")
    return path


def shipped_model_card(name: str = SHIPPED) -> dict[str, Any]:
    """A shipped checkpoint's model card (the ``.json`` file next to it)."""
    return dict(json.loads(shipped_checkpoint(name).with_suffix(".json").read_text("utf-8")))


class IHVINGATPolicy:
    """Decentralised policy of a trained model: greedy, or with conflict-free decoding.

    Attributes:
        actions_total: Actions chosen for active beads since the last :meth:`reset`.
        actions_replaced: Of those, how many differ from the bead's masked argmax
            (always 0 with ``decode="argmax"``).
    """

    def __init__(
        self,
        model: IHVINGAT,
        jit: bool = True,
        decode: str = "argmax",
        margin_um: float = 1.0,
        order: str = "confidence",
        stall_patience: int | None = 5,
        stall_noise: float = 1.0,
        path_prior: float = 0.0,
        yield_cost: float = 0.0,
        yield_horizon: int = 6,
        push_depth: int = 0,
        stall_yield: bool = False,
        give_way: int = 0,
        arrival_cost: float = 0.0,
        temperature: float = 1.0,
        min_prob: float = 0.0,
        prior_thread: bool = True,
        hold_sealing: bool = False,
        make_way: int = 0,
        let_pass: bool = False,
        unblock: int = 0,
        workspace_paths: bool = False,
        safe_draws: bool = False,
        detour_after: int = 0,
        yield_arrivals: int = 0,
        detour_routes: bool = False,
        siding_goal: float = 0.0,
    ) -> None:
        """Wrap ``model`` (put in eval mode; it is not copied).

        Args:
            model: The trained model.
            jit: Run the per-bead branches as frozen TorchScript graphs
                (:meth:`IHVINGAT.compile_for_inference`, same actions, about 1.5 times
                faster on CPU; built at the first :meth:`act`, so a pickled policy
                rebuilds them in its worker process).
            decode: ``"argmax"``: every bead its most likely allowed move. ``"sample"``:
                every bead a move drawn from its masked softmax at ``temperature`` (seeded
                by :meth:`reset`; still the model alone, no decoding help, but two beads
                that wait for each other do not wait for good). ``"safe"``:
                :func:`~oet_agents.ihvin.decode.safe_decode` (the most likely moves that
                keep r_s + ``margin_um`` between the beads, chosen in ``order``).
            margin_um: The safe decoding's margin on r_s between active beads (1 µm, the
                experts' planning margin).
            order: The safe decoding's priority order (``"confidence"`` or ``"distance"``).
            stall_patience: With ``decode="safe"``: a bead whose Chebyshev distance to its
                goal has not fallen below its best for ``stall_patience`` steps is stalled
                (a wall of arrived beads the model walks into, two beads that keep giving
                way to each other in a corridor); while it is, its moves are ordered by
                :func:`~oet_agents.ihvin.decode.detour_scores` (along its shortest path
                around the static obstacles, with ``stall_noise``) instead of the logits,
                and still kept safe. None: never.
            stall_noise: Scale of the Gumbel noise on a stalled bead's scores (its detour
                scores, or with ``stall_yield`` the path prior; in cells of path; seeded
                by :meth:`reset`): it breaks the symmetry of two stalled beads that would
                otherwise swap back and forth.
            path_prior: With ``decode="safe"``: add ``path_prior`` times the static
                shortest-path scores of :func:`~oet_agents.ihvin.decode.path_prior` (minus
                the path cost after the move, in cells, relative to the best move) to the
                logits before decoding; 0: the model's logits alone. The decoding then
                follows the model where it agrees with a shortest path or has a clear
                preference, and the path field where the model is unsure or walks away
                from the goal.
            yield_cost: With ``path_prior``: the path cost (cells) a bead pays for ending a
                move in the way of a bead with further to go (``path_prior``'s rule); 0:
                no yielding.
            yield_horizon: How many cells of the other bead's path count as in its way
                (an arrival counts along the whole path).
            push_depth: With ``decode="safe"`` and a stall rule: a stalled bead may push
                the beads in its way off it, ``push_depth`` deep (PIBT's priority
                inheritance, :func:`~oet_agents.ihvin.decode.safe_decode`'s ``push``; the
                stalled bead farthest from its goal first); its moves then include those
                the action mask forbids only because an active bead stands there. 0: no
                pushing.
            stall_yield: With ``path_prior``: order a stalled bead's moves by the path
                prior with its yield costs (plus ``stall_noise``) instead of by
                :func:`~oet_agents.ihvin.decode.detour_scores` (the path alone), so that a
                stalled bead near its goal still gives way to a bead with further to go.
            give_way: With ``decode="safe"`` and a stall rule: for up to ``give_way``
                steps, a bead that stands in the way of a stalled bead with further to go
                (within r_s + ``margin_um`` of the next ``yield_horizon`` + 1 cells of that
                bead's shortest static path) moves to the nearest cell off that whole
                path and waits there (:func:`~oet_agents.ihvin.decode.
                give_way_scores`), until its own next cells are clear of the path or the
                other bead has arrived. 0: never.
            arrival_cost: With ``path_prior``: a move that arrives costs this many times
                the lengthening of the other beads' shortest static paths that the
                arrived bead would cause (``path_prior``'s ``arrival_cost``), so that a
                bead whose goal lies on others' way arrives after them; a stalled bead
                does not wait for them any longer; 0: not counted.
            temperature: With ``decode="sample"``: the softmax temperature (1: the model's
                own distribution; towards 0: the argmax).
            min_prob: With ``decode="sample"``: draw only among the moves whose
                probability (masked softmax at ``temperature``) is at least ``min_prob``
                (renormalised; the most likely move always stays): the rare draws that
                put a bead next to another are cut, the choice among likely moves stays
                random (0: the full distribution).
            prior_thread: With ``path_prior``: compute the path prior on a second thread
                while the model runs (it needs only the action mask; the same actions
                either way, and on two cores the step's decision is shorter); False: after
                the model, on the calling thread.
            hold_sealing: With ``decode="argmax"`` or ``"sample"``: a bead whose chosen
                move would arrive and wall another active bead off from every free goal of
                its type (arrived beads stay for good:
                :func:`oet_agents.shield.sealing_arrivals`) takes its next move instead: the
                next most likely (argmax), or the same draw without that move (sample).
                A one-step reachability check on the static map and the arrived beads, no
                search and no expert; the safe decoding always does it.
            make_way: With ``hold_sealing``: a bead held back that way makes way, for up
                to ``make_way`` steps, for the nearest bead its arrival would cut off: its
                moves are scored towards the nearest cell that keeps r_s from that bead's
                shortest static path (:func:`~oet_agents.ihvin.decode.give_way_scores`,
                around its own goal), where it waits, until that bead has arrived or the
                held bead's arrival would no longer cut it off
                (:func:`oet_agents.shield.goal_cuts_off`).
                A held bead otherwise tends to wait next to its goal, in the way of the
                bead it must let through first (0: no).
            let_pass: With ``make_way``: once the bead that makes way stands clear of the
                other bead's shortest static path (r_s + ``margin_um`` from every cell of
                it), the other bead takes the next move of that path, where its action
                mask allows it, instead of its own. The model tends to hesitate in the
                passage that the bead making way has just cleared.
            unblock: With ``make_way``: a bead whose Chebyshev distance to its goal has
                not reached a new best for ``unblock`` steps has the active beads that
                stand within r_s + ``margin_um`` of its shortest static path make way for
                it (the farthest from its goal first; a bead making way or being made way
                for is not asked again). Such a turn ends, besides after ``make_way`` steps
                or when either bead is no longer active, once the bead that made way stands
                off the other's path and its own path keeps clear of it (0: no).
            workspace_paths: For a model with ``path_features``: compute them over the
                workspace's static map (the snapshot's free cells, which the camera sees
                whole) where the bead's own map, centred on the bead, does not reach,
                instead of taking that part as free as in training
                (:func:`~oet_agents.ihvin.model.path_features`). Without it a bead off
                the centre can be led towards a wall it cannot see, and back.
            safe_draws: With ``decode="sample"``: the draws go through
                :func:`~oet_agents.ihvin.decode.safe_decode` (keys: the perturbed
                logits): in turn, each bead takes its highest-keyed move that keeps r_s +
                ``margin_um`` from the moves chosen so far (the beads still to choose
                standing), or stays when STOP comes first. The model's own simultaneous
                moves then cannot bring two traps too close; no expert and no search.
            detour_after: With ``decode="argmax"`` or ``"sample"``: a bead chooses only
                among STOP and the moves along a shortest static path to its goal (around
                the static obstacles and the arrived beads), until it has gone
                ``detour_after`` steps without progress and none of those moves is open
                with the other beads standing
                (:func:`~oet_agents.ihvin.decode.progress_blocked`); then the model's other
                moves too. Waiting costs no path; most of the model's detours (dodges of
                beads that would have passed anyway) do. 0: no such limit.
            yield_arrivals: With ``make_way``: a bead whose arrival would make another
                active bead's static path this many cells longer or more stays and makes
                way for it instead, once per goal (:meth:`_yield_arrivals`). 0: off.
            detour_routes: With ``detour_after``: a stuck bead's detours only along a
                shortest way round the other active beads as they stand
                (:func:`~oet_agents.ihvin.decode.route_moves`), where there is one; STOP
                and its shortest static moves stay. False: the model's other moves.
            siding_goal: With ``make_way``: how much a bead that makes way weighs its own
                goal in choosing where to step aside. A siding (a cell off the other
                bead's path) costs the way to it plus ``siding_goal`` times its static
                distance to the bead's goal
                (:func:`~oet_agents.ihvin.decode.give_way_scores`); 0: the nearest siding.

        Raises:
            ValueError: for an unknown ``decode`` or ``order``, a negative margin, noise,
                prior, yield or arrival cost, a temperature that is not > 0, a
                ``path_prior`` without ``decode="safe"``, ``hold_sealing`` with
                ``decode="safe"`` (it is part of that decoding), ``make_way`` without
                ``hold_sealing`` or not an int >= 0, ``let_pass`` or ``unblock`` without
                ``make_way``, ``unblock`` or ``detour_after`` not an int >= 0,
                ``safe_draws`` without ``decode="sample"``, ``detour_after`` with
                ``decode="safe"``, ``workspace_paths`` for a model
                without path features, or a ``stall_patience`` that is not a positive int
                or None.
        """
        from oet_agents.ihvin.decode import ORDERS

        if decode not in DECODES:
            raise ValueError(f"IHVINGATPolicy: decode must be one of {DECODES}, got {decode!r}")
        if order not in ORDERS:
            raise ValueError(f"IHVINGATPolicy: order must be one of {ORDERS}, got {order!r}")
        numbers = {"margin_um": margin_um, "stall_noise": stall_noise, "path_prior": path_prior,
                   "yield_cost": yield_cost, "arrival_cost": arrival_cost,
                   "siding_goal": siding_goal}  # fmt: skip
        for name, value in numbers.items():
            if not value >= 0:
                raise ValueError(f"IHVINGATPolicy: {name} must be >= 0, got {value!r}")
        _check_sampling(decode, temperature, min_prob)
        if stall_patience is not None and (
            not isinstance(stall_patience, int) or stall_patience < 1
        ):
            raise ValueError(f"IHVINGATPolicy: stall_patience must be a positive int or "
                             f"None, got {stall_patience!r}")  # fmt: skip
        counts = {"yield_horizon": yield_horizon, "push_depth": push_depth,
                  "give_way": give_way, "make_way": make_way, "unblock": unblock,
                  "detour_after": detour_after, "yield_arrivals": yield_arrivals}  # fmt: skip
        for name, value in counts.items():
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"IHVINGATPolicy: {name} must be an int >= 0, got {value!r}")
        if give_way and (decode != "safe" or stall_patience is None):
            raise ValueError("IHVINGATPolicy: give_way needs decode='safe' and a stall rule "
                             f"(stall_patience), got decode={decode!r}, "
                             f"stall_patience={stall_patience!r}")  # fmt: skip
        if arrival_cost > 0 and not path_prior > 0:
            raise ValueError("IHVINGATPolicy: arrival_cost needs path_prior > 0 (it is a "
                             "cost in the path prior)")  # fmt: skip
        if stall_yield and not path_prior > 0:
            raise ValueError("IHVINGATPolicy: stall_yield needs path_prior > 0 (it orders "
                             "stalled beads by the path prior)")  # fmt: skip
        if path_prior > 0 and decode != "safe":
            raise ValueError("IHVINGATPolicy: path_prior needs decode='safe' (the argmax "
                             f"decoding is the model's own), got decode={decode!r}")  # fmt: skip
        _check_rules(decode, hold_sealing, make_way, let_pass, unblock, yield_arrivals)
        if siding_goal > 0 and not make_way:
            raise ValueError("IHVINGATPolicy: siding_goal needs make_way (it chooses where "
                             "a bead making way steps aside)")  # fmt: skip
        _check_draw_rules(decode, safe_draws, detour_after, detour_routes)
        if workspace_paths and not getattr(getattr(model, "config", None), "path_features", False):
            raise ValueError("IHVINGATPolicy: workspace_paths needs a model with path features "
                             "(IHVINGATConfig.path_features)")  # fmt: skip
        self.model = model.eval()
        self.jit = jit  # set to False if compiling fails on this platform
        self.decode = decode
        self.margin_um = float(margin_um)
        self.order = order
        self.stall_patience = stall_patience
        self.stall_noise = float(stall_noise)
        self.path_prior = float(path_prior)
        self.yield_cost = float(yield_cost)
        self.yield_horizon = int(yield_horizon)
        self.push_depth = int(push_depth)
        self.stall_yield = bool(stall_yield)
        self.give_way = int(give_way)
        self.arrival_cost = float(arrival_cost)
        self.temperature = float(temperature)
        self.min_prob = float(min_prob)
        self.prior_thread = bool(prior_thread)
        self.hold_sealing = bool(hold_sealing)
        self.make_way = int(make_way)
        self.let_pass = bool(let_pass)
        self.unblock = int(unblock)
        self.workspace_paths = bool(workspace_paths)
        self.safe_draws = bool(safe_draws)
        self.detour_after = int(detour_after)
        self.yield_arrivals = int(yield_arrivals)
        self.detour_routes = bool(detour_routes)
        self.siding_goal = float(siding_goal)
        self.reset()

    @classmethod
    def load(cls, path: str | os.PathLike[str], **kwargs: Any) -> IHVINGATPolicy:
        """The policy of a checkpoint written by :meth:`IHVINGAT.save`.

        ``kwargs`` are the constructor's (``decode``, ``stall_patience``, ...).
        """
        return cls(IHVINGAT.load(path), **kwargs)

    def reset(self, seed: int | None = None) -> None:
        """Reset the counters and the stall watch; ``seed`` seeds the noise.

        The noise is the stall noise, or the draws of ``decode="sample"``.
        """
        self.actions_total = self.actions_replaced = 0
        self._best: dict[AgentID, tuple[float, int, tuple[int, int]]] = {}
        self._rng = np.random.default_rng(seed)
        self._graphs: dict = {}  # move graphs and distance fields, per type and free mask
        self._free: dict = {}  # the free cells of the last arrival state (free_cells)
        self._giving = _GiveWay(self.give_way, self.yield_horizon, self.margin_um)
        # bead making way -> (for whom, since, why: "seal" held back, "block" in the way)
        self._making: dict[AgentID, tuple[AgentID, int, str]] = {}
        self._progress: dict[AgentID, tuple[float, int, tuple[int, int]]] = {}  # unblock
        self._yielded: set[tuple[AgentID, tuple[int, int]]] = set()  # (bead, goal)
        self._step = 0

    def _stalled(self, snapshot: Any, agents: list[AgentID]) -> np.ndarray:
        """Per agent: steps without a new best distance to its goal, if stalled, else 0.

        A bead is stalled after ``stall_patience`` such steps.
        """
        if self.stall_patience is None:
            return np.zeros(len(agents), dtype=np.int64)
        out = _steps_without_progress(self._best, snapshot, agents)
        return np.where(out >= self.stall_patience, out, 0)

    def _decode_safe(
        self,
        snapshot: Any,
        active: list[AgentID],
        logits: torch.Tensor,
        raw: torch.Tensor,
        prepared: tuple[np.ndarray, np.ndarray, Future | None],
    ) -> dict[AgentID, int]:
        """The ``decode="safe"`` joint move from the masked and the raw logits."""
        from oet_agents.ihvin.decode import detour_scores, safe_decode

        scores = logits.numpy().astype(np.float64)
        # moves into active beads' cells, which pushes may take (else unused)
        unmasked = raw.numpy().astype(np.float64) if self.push_depth else scores
        free, stalls, pending = prepared
        prior = None if pending is None else pending.result()
        stalled = stalls > 0
        if prior is not None:
            masked = np.where(np.isfinite(scores), prior, -np.inf)
            top = masked.max(axis=1, keepdims=True)
            ok = np.isfinite(top[:, 0])
            scores[ok] = scores[ok] + self.path_prior * (masked[ok] - top[ok])
        if stalled.any() and self.stall_yield and prior is not None:
            sub = prior[stalled].copy()  # the path prior with yielding, not the logits
            if not self.push_depth:
                sub[~np.isfinite(scores[stalled])] = -np.inf
            if self.stall_noise > 0:
                sub = sub + self.stall_noise * self._rng.gumbel(size=sub.shape)
            scores[stalled] = sub
        elif stalled.any():
            gate = scores[stalled]
            if self.push_depth:
                gate = np.where(np.isfinite(gate), gate, unmasked[stalled])
            scores[stalled] = detour_scores(
                snapshot,
                [a for a, s in zip(active, stalled, strict=True) if s],
                gate,
                free,
                rng=self._rng,
                noise=self.stall_noise,
                graphs=self._graphs,
            )
        if self.give_way:
            self._giving.apply(snapshot, active, stalled, scores, free, self._graphs)
        push = None
        if self.push_depth and stalled.any():
            # the farthest from its goal first (it has the right of way, as in the
            # yield rule), then the longest stalled, then the first row
            rows = [snapshot.index(a) for a in active]
            gap = np.abs(snapshot.cells[rows] - snapshot.goals[rows]).max(axis=1)
            tie = np.linspace(1e-4, 0.0, len(active), endpoint=False)
            push = np.where(stalled, 1.0 + gap + 1e-3 * np.minimum(stalls, 999) + tie, 0.0)
        return safe_decode(
            snapshot,
            active,
            scores,
            free,
            margin_um=self.margin_um,
            order=self.order,
            push=push,
            push_depth=max(self.push_depth, 1),
        )

    def _prepare_safe(
        self, snapshot: Any, active: list[AgentID], allowed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, Future | None] | None:
        """With ``decode="safe"``: the step's free cells, stall counts and path prior.

        :func:`~oet_agents.ihvin.decode.path_prior` reads only which moves the logits allow
        (finite), so it starts from the action mask before the model runs: on a second
        thread with ``prior_thread`` (the model's compiled branches release the GIL), or
        already done; None without ``path_prior``. None for the other decodings.
        """
        if self.decode != "safe":
            return None
        from oet_agents.ihvin.decode import free_cells, path_prior

        free = free_cells(snapshot, self._free)
        stalls = self._stalled(snapshot, active)
        if not self.path_prior > 0:
            return free, stalls, None
        # allowed moves as the masked logits mark them; with pushes, every move
        gate = np.zeros(allowed.shape) if self.push_depth else np.where(allowed, 0.0, -np.inf)
        job = functools.partial(
            path_prior,
            snapshot,
            active,
            gate,
            free,
            self.yield_cost,
            horizon=self.yield_horizon,
            margin_um=self.margin_um,
            graphs=self._graphs,
            # a stalled bead no longer waits for others before arriving
            arrival_cost=np.where(stalls > 0, 0.0, self.arrival_cost),
        )
        if self.prior_thread:
            return free, stalls, _prior_pool().submit(job)
        done: Future = Future()
        done.set_result(job())
        return free, stalls, done

    def _unseal(
        self, snapshot: Any, active: list[AgentID], keys: np.ndarray, chosen: dict[AgentID, int]
    ) -> tuple[dict[AgentID, int], set[AgentID]]:
        """``chosen`` with each arrival that seals a goal off replaced (``hold_sealing``).

        ``keys`` (``(len(active), 9)``, ``-inf`` for a forbidden move) are what the
        decoding took the argmax of; a sealing arrival's key is dropped and the bead takes
        the argmax of the rest, up to :data:`~oet_agents.ihvin.decode.SEALING_RETRIES`
        times (the beads' new moves can seal in turn); arrivals still sealing then stay.
        Also returns the beads held back.
        """
        from oet_agents.ihvin.decode import SEALING_RETRIES, _sealing_arrivals, free_cells

        free = free_cells(snapshot, self._free)
        keys = keys.copy()
        where = {a: k for k, a in enumerate(active)}
        held: set[AgentID] = set()
        for _ in range(SEALING_RETRIES):
            sealing = _sealing_arrivals(snapshot, chosen, free)
            if not sealing:
                return chosen, held
            held.update(sealing)
            chosen = dict(chosen)
            for a in sealing:
                k = where[a]
                keys[k, chosen[a]] = -np.inf
                chosen[a] = int(keys[k].argmax()) if np.isfinite(keys[k]).any() else 0
        sealing = _sealing_arrivals(snapshot, chosen, free)
        return {a: (0 if a in sealing else v) for a, v in chosen.items()}, held

    def _sealing_rules(
        self,
        snapshot: Any,
        active: list[AgentID],
        allowed: np.ndarray,
        keys: np.ndarray,
        chosen: dict[AgentID, int],
    ) -> dict[AgentID, int]:
        """``hold_sealing`` and ``make_way`` on the decoded ``chosen`` (``keys``: its keys)."""
        if self.unblock:
            self._start_unblocking(snapshot, active)
        if self.make_way and self._making:
            from oet_agents.ihvin.decode import free_cells, keep_clear

            chosen, ruled = self._make_way(snapshot, active, allowed, chosen)
            free = free_cells(snapshot, self._free)
            chosen = keep_clear(snapshot, chosen, ruled, free, self.margin_um)
            # a bead that makes way keeps its siding move, unless that arrives and seals
            for a in self._making:
                if a in chosen:
                    keys[active.index(a)] = np.where(
                        np.arange(keys.shape[1]) == chosen[a], 0.0, -np.inf
                    )
        chosen, held = self._unseal(snapshot, active, keys, chosen)
        if self.make_way and held:
            self._start_making_way(snapshot, held)
        if self.yield_arrivals:
            chosen = self._yield_arrivals(snapshot, active, chosen)
        return chosen

    def _yield_arrivals(
        self, snapshot: Any, active: list[AgentID], chosen: dict[AgentID, int]
    ) -> dict[AgentID, int]:
        """``yield_arrivals``: an arrival that lengthens another bead's path waits for it.

        A bead whose move arrives, and whose arrival would make another active bead's
        static path ``yield_arrivals`` cells longer or more
        (:func:`~oet_agents.ihvin.decode.arrival_lengthening`), stays and makes way for the
        bead it lengthens most (a ``make_way`` turn, as for an arrival that seals a goal
        off: it ends once its goal keeps clear of that bead's path). Once per bead and
        goal, and only where staying keeps the constraints with this step's other moves.
        """
        from oet_agents.ihvin.decode import _arrives, arrival_lengthening, free_cells
        from oet_agents.shield import violations

        free = free_cells(snapshot, self._free)
        out = dict(chosen)
        paths: dict[str, Any] = {}  # the static paths of this step
        for a in sorted(active):
            if a in self._making or not _arrives(snapshot, a, out[a]):
                continue
            r, c = (int(x) for x in snapshot.goals[snapshot.index(a)])
            goal = (r, c)
            if (a, goal) in self._yielded:
                continue
            longer = arrival_lengthening(snapshot, a, free, self._graphs, paths)
            if not longer:
                continue
            b = max(sorted(longer), key=longer.__getitem__)
            if longer[b] < self.yield_arrivals:
                continue
            trial = {**out, a: 0}
            if violations(snapshot, trial, free, self.margin_um):
                continue  # staying would bring it too close to a bead moving in
            out = trial
            self._yielded.add((a, goal))
            self._start_turn(a, b)
        return out

    def _make_way(
        self, snapshot: Any, active: list[AgentID], allowed: np.ndarray, chosen: dict[AgentID, int]
    ) -> tuple[dict[AgentID, int], list[AgentID]]:
        """``chosen`` with the beads that make way (``make_way``) moved off the others' paths.

        Also returns the beads whose moves the rule set (those making way, and with
        ``let_pass`` the beads they let pass).

        First drops the beads whose turn is over: it, or the bead it makes way for, no
        longer active; ``make_way`` steps done; or its arrival no longer cuts that bead off
        and its goal keeps r_s + ``margin_um`` from that bead's static path (while the bead
        still has to pass the goal, the turn goes on: back at its goal, the bead that made
        way would stand in its way again).
        """
        from oet_agents.ihvin.decode import (
            free_cells,
            give_way_scores,
            goal_distances,
            near_path,
            static_path,
        )
        from oet_agents.shield import goal_cuts_off

        free = free_cells(snapshot, self._free)
        rows = {a: k for k, a in enumerate(active)}
        chosen = dict(chosen)
        ruled: list[AgentID] = []
        for a, (b, since, why) in list(self._making.items()):
            if a not in rows or b not in rows or self._step - since >= self.make_way:
                del self._making[a]
                continue
            i = snapshot.index(a)
            path = static_path(snapshot, b, free, self._graphs)
            if why == "seal":
                done = b not in goal_cuts_off(snapshot, a, free) and not near_path(
                    snapshot, a, b, snapshot.goals[i], path, self.margin_um
                )
            else:  # off b's path, and its own path keeps clear of b's
                own = static_path(snapshot, a, free, self._graphs)
                done = not near_path(snapshot, a, b, own, path, self.margin_um)
            if done:
                del self._making[a]
                continue
            # around its own goal: arriving there is what would wall b in
            around = np.array(free)
            around[int(snapshot.agent_types[i]), snapshot.goals[i, 0], snapshot.goals[i, 1]] = False
            goal_dist = None
            if self.siding_goal > 0:
                goal_dist = goal_distances(snapshot, a, free, self._graphs)
            sc = give_way_scores(snapshot, a, b, path, around, self.margin_um,
                                 goal_dist=goal_dist, goal_weight=self.siding_goal)  # fmt: skip
            sc[~allowed[rows[a]]] = -np.inf
            if np.isfinite(sc).any():
                chosen[a] = int(sc.argmax())
                ruled.append(a)
            if (
                self.let_pass
                and len(path) > 1
                and not near_path(snapshot, a, b, snapshot.cells[i], path, self.margin_um)
            ):  # a stands clear: b takes the next move of its path
                move = delta_to_action(*(int(d) for d in path[1] - path[0]))
                if allowed[rows[b], move]:
                    chosen[b] = move
                    ruled.append(b)
        return chosen, ruled

    def _start_making_way(self, snapshot: Any, held: set[AgentID]) -> None:
        """Each bead held back this step makes way for the nearest bead it would cut off."""
        from oet_agents.ihvin.decode import free_cells
        from oet_agents.shield import goal_cuts_off

        free = free_cells(snapshot, self._free)
        for a in sorted(held - set(self._making)):
            cut = goal_cuts_off(snapshot, a, free)
            if not cut:
                continue  # held with another arrival of the step; alone it seals nothing
            here = snapshot.cells[snapshot.index(a)]
            b = min(cut, key=lambda c: (np.abs(snapshot.cells[snapshot.index(c)] - here).max(), c))
            self._start_turn(a, b)

    def _start_turn(self, a: AgentID, b: AgentID) -> None:
        """``a``, held back from its goal, makes way for ``b`` from this step on."""
        self._making[a] = (b, self._step, "seal")
        if self._making.get(b, (None,))[0] == a:
            del self._making[b]  # b cannot pass before a lets it by: a goes first

    def _start_unblocking(self, snapshot: Any, active: list[AgentID]) -> None:
        """``unblock``: the beads in the way of a stalled bead's static path make way."""
        from oet_agents.ihvin.decode import free_cells, near_path, static_path

        steps = _steps_without_progress(self._progress, snapshot, active)
        stalled = [a for a, n in zip(active, steps.tolist(), strict=True) if n >= self.unblock]
        if not stalled:
            return
        free = free_cells(snapshot, self._free)
        busy = set(self._making) | {b for b, _, _ in self._making.values()}
        paths = {b: static_path(snapshot, b, free, self._graphs) for b in stalled}
        for b in sorted(stalled, key=lambda b: (-len(paths[b]), b)):  # the farthest first
            if b in busy or len(paths[b]) < 2:
                continue
            for a in active:
                if a == b or a in busy:
                    continue
                i = snapshot.index(a)
                if near_path(snapshot, a, b, snapshot.cells[i], paths[b], self.margin_um):
                    self._making[a] = (b, self._step, "block")
                    busy.update((a, b))

    def _detours(self, snapshot: Any, active: list[AgentID], allowed: np.ndarray) -> np.ndarray:
        """``(len(active), 9)``: the moves ``detour_after`` takes away this step.

        The allowed moves off every shortest static path, except for a bead that has gone
        ``detour_after`` steps without progress and has none of its shortest moves open
        with the others standing; with ``detour_routes``, such a bead keeps off its other
        moves too but for those along a shortest way round the standing beads, where one
        exists. (Well under a millisecond at 25 beads: on the path prior's thread it
        waited for the GIL behind the model's Python and was slower.)
        """
        from oet_agents.ihvin.decode import (
            free_cells,
            progress_blocked,
            route_moves,
            shortest_moves,
        )

        free = free_cells(snapshot, self._free)
        shortest = shortest_moves(snapshot, active, free, self._graphs)
        detour = allowed & ~shortest
        stuck = _steps_without_progress(self._progress, snapshot, active) >= self.detour_after
        rows = np.flatnonzero(stuck & detour.any(axis=1))
        if rows.size:
            blocked = progress_blocked(
                snapshot, [active[k] for k in rows], shortest[rows], free, self.margin_um
            )
            if not self.detour_routes:
                detour[rows[blocked]] = False
                return detour
            for k in rows[blocked].tolist():
                route = route_moves(snapshot, active[k], free, self.margin_um, self._graphs)
                detour[k] = False if route is None else detour[k] & ~route
        return detour

    def _draw(
        self, snapshot: Any, active: list[AgentID], logits: torch.Tensor
    ) -> tuple[dict[AgentID, int], np.ndarray]:
        """``decode="sample"``: the drawn moves, and the keys they are the argmax of."""
        noise = self._rng.gumbel(size=tuple(logits.shape))  # Gumbel-max: softmax(logits / T)
        scaled = logits.numpy().astype(np.float64) / self.temperature
        if self.min_prob > 0:  # cut the unlikely moves; the most likely one stays
            top = scaled.max(axis=1, keepdims=True)
            p = np.exp(scaled - top)
            p /= p.sum(axis=1, keepdims=True)
            scaled = np.where((p >= self.min_prob) | (scaled == top), scaled, -np.inf)
        keys = scaled + noise
        if not self.safe_draws:
            return dict(zip(active, keys.argmax(axis=1).tolist(), strict=True)), keys
        from oet_agents.ihvin.decode import free_cells, safe_decode

        # each bead its best-keyed move that keeps the constraints
        free = free_cells(snapshot, self._free)
        return safe_decode(snapshot, active, keys, free, margin_um=self.margin_um), keys

    def stats(self) -> dict[str, float]:
        """The counters as a dict (``oet_agents.evaluate`` stores it per episode)."""
        total, replaced = self.actions_total, self.actions_replaced
        return {
            "actions_total": total,
            "actions_replaced": replaced,
            "replace_rate": replaced / total if total else 0.0,
        }

    @torch.no_grad()
    def act(
        self, observations: Mapping[AgentID, Any], infos: Mapping[AgentID, Mapping[str, Any]]
    ) -> dict[AgentID, int]:
        """An action (0-8) for every agent in ``observations``.

        Raises:
            ValueError: if the infos carry no snapshot.
        """
        agents = list(observations)
        if not agents:
            return {}
        snapshot = snapshot_of(infos, agents[0])
        active = [a for a in agents if int(snapshot.status[snapshot.index(a)]) == _ACTIVE]
        actions: dict[AgentID, int] = {a: 0 for a in agents}
        if not active:
            return actions
        if self.jit and self.model._inference is None:
            self.jit = self.model.compile_for_inference()  # False: stay eager from now on
        if self.model.training:  # eval() walks every submodule, a cost on every step
            self.model.eval()
        inputs = inputs_from_env({a: observations[a] for a in active}, infos)
        if self.workspace_paths:
            from oet_agents.ihvin.decode import free_cells

            kinds = snapshot.agent_types[[snapshot.index(a) for a in active]]
            known = free_cells(snapshot, self._free)[kinds]
            inputs["workspace_free"] = torch.from_numpy(np.ascontiguousarray(known))[None]
        masks = np.stack(
            [
                np.asarray(infos[a].get("action_mask", observations[a]["action_mask"]))
                for a in active
            ]
        )
        allowed = torch.from_numpy(masks.astype(bool))
        allowed[:, 0] = True  # STOP is always allowed
        prepared = self._prepare_safe(snapshot, active, allowed.numpy())
        try:
            logits = raw = self.model(**inputs)[0]
        except BaseException:
            if prepared is not None and prepared[2] is not None:
                prepared[2].exception()  # the prior uses the caches: let it finish first
            raise
        logits = logits.masked_fill(~allowed, float("-inf"))
        greedy = dict(zip(active, logits.argmax(dim=-1).tolist(), strict=True))
        chosen = greedy
        if self.detour_after:
            detours = self._detours(snapshot, active, allowed.numpy())
            logits = logits.masked_fill(torch.from_numpy(detours), float("-inf"))
            chosen = dict(zip(active, logits.argmax(dim=-1).tolist(), strict=True))
        keys = None  # per bead and move: the key whose argmax is the chosen move
        if self.decode == "sample":
            chosen, keys = self._draw(snapshot, active, logits)
        elif self.decode == "safe":
            assert prepared is not None
            chosen = self._decode_safe(snapshot, active, logits, raw, prepared)
        self._step += 1
        if self.hold_sealing:
            base = logits.numpy().astype(np.float64) if keys is None else keys
            chosen = self._sealing_rules(snapshot, active, allowed.numpy(), base, chosen)
        self.actions_total += len(active)
        self.actions_replaced += sum(chosen[a] != greedy[a] for a in active)
        actions.update({a: int(v) for a, v in chosen.items()})
        return actions


def _steps_without_progress(
    best: dict[AgentID, tuple[float, int, tuple[int, int]]], snapshot: Any, agents: list[AgentID]
) -> np.ndarray:
    """Per agent: steps since its Chebyshev distance to its goal reached a new best.

    ``best`` is the record :func:`oet_agents.shield.steps_without_progress` keeps (updated).
    """
    from oet_agents.shield import steps_without_progress

    out = np.zeros(len(agents), dtype=np.int64)
    for k, a in enumerate(agents):
        i = snapshot.index(a)
        dist = float(np.abs(snapshot.cells[i] - snapshot.goals[i]).max())  # Chebyshev
        out[k] = steps_without_progress(best, snapshot, a, dist)
    return out


def _check_rules(
    decode: str,
    hold_sealing: bool,
    make_way: int,
    let_pass: bool,
    unblock: int,
    yield_arrivals: int = 0,
) -> None:
    """Each of ``IHVINGATPolicy``'s sealing and make-way rules with the ones it needs."""
    if hold_sealing and decode == "safe":
        raise ValueError("IHVINGATPolicy: hold_sealing is for decode='argmax' or "
                         "'sample'; decode='safe' always holds sealing arrivals")  # fmt: skip
    if make_way and not hold_sealing:
        raise ValueError("IHVINGATPolicy: make_way needs hold_sealing=True (it is what "
                         "a bead held back for sealing does)")  # fmt: skip
    if let_pass and not make_way:
        raise ValueError("IHVINGATPolicy: let_pass needs make_way (it is how the other "
                         "bead passes the one that makes way)")  # fmt: skip
    if unblock and not make_way:
        raise ValueError("IHVINGATPolicy: unblock needs make_way (it is what the beads "
                         "in a stalled bead's way do)")  # fmt: skip
    if yield_arrivals and not make_way:
        raise ValueError("IHVINGATPolicy: yield_arrivals needs make_way (it is what the "
                         "bead that waits does)")  # fmt: skip


def _check_draw_rules(
    decode: str, safe_draws: bool, detour_after: int, detour_routes: bool
) -> None:
    """``safe_draws``, ``detour_after`` and ``detour_routes`` with what each needs."""
    if safe_draws and decode != "sample":
        raise ValueError(f"IHVINGATPolicy: safe_draws needs decode='sample', got "
                         f"decode={decode!r}")  # fmt: skip
    if detour_routes and not detour_after:
        raise ValueError("IHVINGATPolicy: detour_routes needs detour_after (it narrows "
                         "the detours that rule lets a stuck bead take)")  # fmt: skip
    if detour_after and decode == "safe":
        raise ValueError("IHVINGATPolicy: detour_after is for decode='argmax' or "
                         "'sample' (the safe decoding has path_prior)")  # fmt: skip


def _check_sampling(decode: str, temperature: float, min_prob: float) -> None:
    if not temperature > 0:
        raise ValueError(f"IHVINGATPolicy: temperature must be > 0, got {temperature!r}")
    if not 0 <= min_prob < 1:
        raise ValueError(f"IHVINGATPolicy: min_prob must be in [0, 1), got {min_prob!r}")
    if min_prob > 0 and decode != "sample":
        raise ValueError(f"IHVINGATPolicy: min_prob needs decode='sample', got decode={decode!r}")


_PRIOR_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _prior_pool() -> ThreadPoolExecutor:
    """The thread that computes path priors (one per process: a forked child makes its own)."""
    global _PRIOR_POOL
    if _PRIOR_POOL is None or _PRIOR_POOL[0] != os.getpid():
        _PRIOR_POOL = (os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="ihvin-prior"))
    return _PRIOR_POOL[1]


class _GiveWay:
    """The give-way rule's state (``IHVINGATPolicy(give_way=...)``): who gives way to whom.

    A stalled bead (the *leader*) whose next ``horizon`` cells of its shortest static path
    pass within r_s + ``margin_um`` of a bead with less far to go makes that bead give way:
    its moves are scored towards the nearest cell off the leader's whole path
    (:func:`~oet_agents.ihvin.decode.give_way_scores`), where it waits. If it can reach
    no such cell but the leader can reach one off its path, the leader gives way instead
    (two beads in a dead-end corridor). A bead gives way for at most ``steps`` steps,
    until the leader arrives, or until its own next four path cells are clear of the
    leader's path.
    """

    def __init__(self, steps: int, horizon: int, margin_um: float) -> None:
        self.steps, self.horizon, self.margin_um = steps, horizon, margin_um
        self.giving: dict[AgentID, tuple[AgentID, int]] = {}  # bead -> (to whom, since)
        self.step = 0

    def apply(
        self,
        snapshot: Any,
        active: list[AgentID],
        stalled: np.ndarray,
        scores: np.ndarray,
        free: np.ndarray,
        graphs: dict,
    ) -> None:
        """Update who gives way, and put their siding scores into ``scores`` (in place)."""
        self.step += 1
        now = _GiveWayStep(snapshot, active, scores, free, graphs, self.margin_um)
        for j, (i, since) in list(self.giving.items()):
            if (
                i not in now.rows
                or j not in now.rows
                or self.step - since > self.steps
                or not now.near(now.path(j)[:4], j, i)  # its next cells are clear of i's way
            ):
                del self.giving[j]
        leaders = sorted(
            (a for a, s in zip(active, stalled, strict=True) if s and a not in self.giving),
            key=lambda a: (-now.cost(a), now.rows[a]),
        )
        for i in leaders:
            if i not in self.giving:  # not made to give way by an earlier leader
                self._form(now, i)
        for j, (i, _) in self.giving.items():
            sc = now.siding(j, i)
            if np.isfinite(sc).any():
                scores[now.rows[j]] = sc

    def _form(self, now: _GiveWayStep, i: AgentID) -> None:
        """Make the beads in leader ``i``'s next cells give way (or ``i`` itself)."""
        rank = (now.cost(i), -now.rows[i])
        for j in now.rows:
            if j == i or j in self.giving or (now.cost(j), -now.rows[j]) >= rank:
                continue
            if not now.near(now.cells(j), j, i, 1 + self.horizon):
                continue
            if np.isfinite(now.siding(j, i)).any() or not np.isfinite(now.siding(i, j)).any():
                self.giving[j] = (i, self.step)
            else:  # j can reach no siding, i can: i gives way to j
                self.giving[i] = (j, self.step)
                return


class _GiveWayStep:
    """One step's paths, path costs and siding scores, each computed once."""

    def __init__(
        self,
        snapshot: Any,
        active: list[AgentID],
        scores: np.ndarray,
        free: np.ndarray,
        graphs: dict,
        margin_um: float,
    ) -> None:
        from oet_agents.shield import pair_limits

        self.snapshot, self.scores, self.free, self.graphs = snapshot, scores, free, graphs
        self.margin_um = margin_um
        self.rows = {a: k for k, a in enumerate(active)}
        self.limit = pair_limits(snapshot, margin_um)
        self._paths: dict[AgentID, np.ndarray] = {}
        self._sidings: dict[tuple[AgentID, AgentID], np.ndarray] = {}

    def cells(self, a: AgentID) -> np.ndarray:
        return np.asarray(self.snapshot.cells[self.snapshot.index(a)])[None]

    def path(self, a: AgentID) -> np.ndarray:
        from oet_agents.ihvin.decode import static_path

        if a not in self._paths:
            self._paths[a] = static_path(self.snapshot, a, self.free, self.graphs)
        return self._paths[a]

    def cost(self, a: AgentID) -> float:
        p = self.path(a)
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    def near(self, cells: np.ndarray, a: AgentID, b: AgentID, upto: int | None = None) -> bool:
        """Some of ``cells`` (bead ``a``'s) is within the pair's r_s of ``b``'s path."""
        snap = self.snapshot
        reach2 = (self.limit[snap.index(a), snap.index(b)] / snap.cell_um) ** 2
        gap = cells[:, None, :] - self.path(b)[None, :upto, :]
        return bool(((gap**2).sum(axis=2) < reach2).any())

    def siding(self, j: AgentID, i: AgentID) -> np.ndarray:
        """``j``'s scores towards the nearest cell off ``i``'s way, the mask applied."""
        from oet_agents.ihvin.decode import give_way_scores

        if (j, i) not in self._sidings:
            sc = give_way_scores(self.snapshot, j, i, self.path(i), self.free, self.margin_um)
            sc[~np.isfinite(self.scores[self.rows[j]])] = -np.inf
            self._sidings[j, i] = sc
        return self._sidings[j, i]


def make_ihvin_gat(
    path: str | os.PathLike[str] | None = None,
    shield: bool = False,
    expert: str = "cbs",
    **options: Any,
) -> Any:
    """``make_policy("ihvin-gat", path=..., shield=...)``: a trained checkpoint's policy.

    Args:
        path: A checkpoint written by ``oet train`` (``best.pt``) or :meth:`IHVINGAT.save`;
            None: the checkpoint shipped with the package (:func:`shipped_checkpoint`,
            trained on the paper's 18-bead data set; its card: :func:`shipped_model_card`).
        shield: Wrap the policy in the Algorithm 1 shield
            (:class:`oet_agents.shield.ShieldedPolicy`) with ``expert`` as the repair.
        expert: The shield's expert.
        **options: :class:`IHVINGATPolicy`'s keyword arguments (``decode``, ``order``,
            ``stall_patience``, ``path_prior``, ...; all but ``margin_um``), and with
            ``shield=True`` the shield's (``patience``, ``margin_um``) and its expert's.

    Raises:
        oet_agents.ihvin.model.CheckpointError: for a file that is not a loadable checkpoint
            of this architecture (the message names the mismatch).
        TypeError: for an option that is neither the policy's nor, with ``shield=True``,
            the shield's or its expert's (without the shield, nothing would take it).
    """
    known = set(inspect.signature(IHVINGATPolicy.__init__).parameters) - {"self", "model"}
    known.discard("margin_um")  # the shield's, as before (the decoding keeps 1 µm)
    mine = {k: options.pop(k) for k in list(options) if k in known}
    policy = IHVINGATPolicy.load(shipped_checkpoint() if path is None else path, **mine)
    if not shield:
        if options:
            raise TypeError(
                f"make_policy('ihvin-gat'): unknown option(s) {sorted(options)}; the "
                f"policy's are {sorted(known)} (the shield's and its expert's need shield=True)"
            )
        return policy
    from oet_agents.shield import ShieldedPolicy

    return ShieldedPolicy(policy, expert=expert, **options)
