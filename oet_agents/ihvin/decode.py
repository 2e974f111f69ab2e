"""Conflict-free decoding of a step's per-bead action distributions, without an expert.

The model gives every active bead a distribution over the nine moves; the greedy policy
takes each bead's most likely move on its own, so two beads that both move can break
their safe distance r_s between them (the action mask only knows where the other beads
*stand*). :func:`safe_decode` picks the joint move bead by bead instead, in a fixed
priority order, each bead taking its most likely move that keeps r_s (plus the planning
margin) from the moves already chosen and from the beads still to choose, which are
taken to stand where they are. Staying is then always possible for a bead (every
earlier bead has kept clear of the cell it stands on), so the joint move it returns
keeps the constraints of :func:`oet_agents.shield.violations` whenever the state it
starts from does. Like the paper's Algorithm 1 check it runs before execution; unlike
it, the repair is the model's own next-best move, not the expert's.

The priority order is the model's confidence (the largest probability first): a bead
whose move the model is sure of goes first, an unsure one adapts to it.

Arrivals that would wall a bead of the same type off from every free goal
(:func:`oet_agents.shield.sealing_arrivals`) are forbidden for the step: it is decoded
again without them (up to :data:`SEALING_RETRIES` times), so those beads take their next
best moves and the others adapt; an arrival that still seals after that is held back if
holding it keeps the constraints. The other arrivals of the step go through.

A decentralised policy can also stall: a bead that walks into a wall of arrived beads
again and again, or two beads that keep giving way to each other in a corridor.
:class:`~oet_agents.ihvin.policy.IHVINGATPolicy` watches for that and orders a stalled
bead's moves by :func:`detour_scores` (its shortest static path to the goal, with noise
that breaks the symmetry between two stalled beads) instead of by the logits; the joint
move is still decoded safely.

The guided decoding (``make_policy("ihvin-gat-guided")``) adds :func:`path_prior` to the
logits of every bead before the safe decoding: the same static path scores, and a cost
for ending a move in the way of a bead with further to go, so that a bead near its goal
lets a passing bead through before it arrives; its stalled beads follow those scores,
yield included, with less noise, and a bead in a stalled bead's way moves to the nearest
cell off that bead's path (:func:`give_way_scores`, the policy's ``give_way``).

:func:`safe_decode` can also let some beads push others out of their way (``push``, as
PIBT's priority inheritance): the policy offers it to stalled beads (``push_depth``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from oet_gym.actions import ACTION_DELTAS
from oet_gym.safe_distance import min_distance_during_moves
from oet_gym.task.grid import cell_centres
from oet_gym.task.snapshot import ACTIVE, ARRIVED, TaskSnapshot
from oet_gym.types import AgentID

__all__ = [
    "ORDERS",
    "arrival_lengthening",
    "detour_scores",
    "free_cells",
    "give_way_scores",
    "goal_distances",
    "path_prior",
    "safe_decode",
    "static_path",
]

#: Priority orders :func:`safe_decode` accepts.
ORDERS = ("confidence", "distance")


def free_cells(snapshot: TaskSnapshot, cache: dict | None = None) -> np.ndarray:
    """The ``(T, H, W)`` cells each bead type may occupy (``MAPFProblem.from_snapshot``'s).

    They depend only on the static map (walls, obstacles, debris) and the arrived beads, so
    a caller that keeps ``cache`` (a dict) between the steps of an episode computes them
    once per arrival; the returned array is read-only.
    """
    arrived = np.flatnonzero(snapshot.status == ARRIVED)
    parts = (
        snapshot.bead_radii, snapshot.safe_distances, snapshot.obstacle_cells,
        snapshot.debris, arrived, snapshot.cells[arrived], snapshot.agent_types[arrived],
    )  # fmt: skip
    arrays = [(np.shape(x), np.asarray(x).dtype.str, np.asarray(x).tobytes()) for x in parts]
    key = (tuple(snapshot.grid_shape), float(snapshot.cell_um), *arrays)
    if cache is not None and cache.get("key") == key:
        return cache["free"]
    from oet_agents.mapf import MAPFProblem

    free = MAPFProblem.from_snapshot(snapshot, agents=[]).free
    free.flags.writeable = False
    if cache is not None:
        cache["key"], cache["free"] = key, free
    return free


def safe_decode(
    snapshot: TaskSnapshot,
    agents: Sequence[AgentID],
    logits: np.ndarray,
    free: np.ndarray | None = None,
    margin_um: float = 1.0,
    order: str = "confidence",
    push: np.ndarray | None = None,
    push_depth: int = 2,
) -> dict[AgentID, int]:
    """A conflict-free joint move from per-bead logits (module doc).

    Args:
        snapshot: The state before the move.
        agents: The active beads the logits belong to, one row each.
        logits: ``(len(agents), 9)`` masked logits (``-inf`` for a move the action mask
            forbids). A bead takes its moves in the order of its logits until one is
            safe, and stops at STOP or at the first ``-inf``; it stays when none is safe.
        free: Optional ``(T, H, W)`` cells each bead type may occupy
            (:class:`oet_agents.mapf.MAPFProblem`'s; computed if None).
        margin_um: Added to r_s between two active beads (the expert's planning margin).
        order: ``"confidence"`` (the bead with the most probable move decides first) or
            ``"distance"`` (the bead farthest from its goal first).
        push: Optional ``(len(agents),)`` priorities of the beads that may push others out
            of their way (0: may not), as PIBT's priority inheritance: these beads decide
            first, the highest priority first (then in ``order``), and a move of theirs
            that is blocked only by beads still to choose, standing where they are, is
            taken if those beads can all step out of its way first: each takes its own
            best move other than staying and arriving (in the order of its logits, STOP
            and ``-inf`` skipped) that keeps the constraints, and may push further beads
            in turn, up to ``push_depth`` beads deep. If they cannot, the bead tries its
            next move. A move that arrives does not push.
        push_depth: How deep a push may chain (1: the beads pushed may not push).

    Returns:
        An action for every agent in ``agents``.

    Raises:
        ValueError: for an unknown ``order``, logits or ``push`` of the wrong shape, or a
            ``push_depth`` below 1.
    """
    logits, push = _check_decode_args(agents, logits, order, push, push_depth)
    if not len(agents):
        return {}
    if free is None:
        free = free_cells(snapshot)
    rows = np.array([snapshot.index(a) for a in agents], dtype=np.int64)
    args = (snapshot, rows, free, margin_um, order, push, push_depth)
    out = dict(zip(agents, _decode_once(logits, *args).tolist(), strict=True))
    where = {a: k for k, a in enumerate(agents)}
    for _ in range(SEALING_RETRIES):
        sealing = _sealing_arrivals(snapshot, out, free)
        if not sealing:
            return out
        # Decode again with the sealing arrivals forbidden: those beads take their next
        # best moves (a bead in another's way steps aside instead of standing next to
        # its goal), and the beads after them adapt.
        logits = logits.copy()
        for a in sealing:
            logits[where[a], out[a]] = -np.inf
        out = dict(zip(agents, _decode_once(logits, *args).tolist(), strict=True))
    held, _ = _hold_sealing(snapshot, out, free, margin_um)
    return out if held is None else held


#: How often :func:`safe_decode` decodes a step again without the arrivals that seal a
#: goal off (then it holds back any left, where that keeps the constraints).
SEALING_RETRIES = 3


def _decode_once(
    logits: np.ndarray,
    snapshot: TaskSnapshot,
    rows: np.ndarray,
    free: np.ndarray,
    margin_um: float,
    order: str,
    push: np.ndarray | None,
    push_depth: int,
) -> np.ndarray:
    """The chosen action per row of ``logits``: one pass of :func:`safe_decode`."""
    move = _JointMove(snapshot, rows, logits, free, margin_um)
    if push is None:
        move.place_far()
    for k in _decode_order(snapshot, rows, logits, order, push).tolist():
        if move.decided[k]:
            continue  # pushed out of the way already
        depth = push_depth if push is not None and push[k] > 0 else 0
        for action in np.argsort(-logits[k], kind="stable").tolist():
            if action == 0 or not np.isfinite(logits[k, action]):
                break  # STOP, or nothing allowed beyond: stay
            if move.place(k, action, depth):
                break
        move.decided[k] = True
    return move.chosen


def _check_decode_args(
    agents: Sequence[AgentID],
    logits: np.ndarray,
    order: str,
    push: np.ndarray | None,
    push_depth: int,
) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`safe_decode`'s logits and push as float arrays, checked."""
    if order not in ORDERS:
        raise ValueError(f"safe_decode: order must be one of {ORDERS}, got {order!r}")
    logits = np.asarray(logits, dtype=np.float64)
    if logits.shape != (len(agents), len(ACTION_DELTAS)):
        raise ValueError(f"safe_decode: logits must have shape ({len(agents)}, "
                         f"{len(ACTION_DELTAS)}), got {logits.shape}")  # fmt: skip
    if push is not None:
        push = np.asarray(push, dtype=np.float64)
        if push.shape != (len(agents),):
            raise ValueError(f"safe_decode: push must have shape ({len(agents)},), "
                             f"got {push.shape}")  # fmt: skip
    if not isinstance(push_depth, int) or push_depth < 1:
        raise ValueError(f"safe_decode: push_depth must be an int >= 1, got {push_depth!r}")
    return logits, push


def _decode_order(
    snapshot: TaskSnapshot,
    rows: np.ndarray,
    logits: np.ndarray,
    order: str,
    push: np.ndarray | None,
) -> np.ndarray:
    """The order in which :func:`safe_decode`'s beads choose (indices into ``rows``)."""
    if order == "confidence":
        top = logits.max(axis=1)
        top = np.where(np.isfinite(top), top, 0.0)
        total = np.exp(logits - top[:, None]).sum(axis=1)
        confidence = np.divide(1.0, total, out=np.zeros_like(total), where=total > 0)
        priority = np.argsort(-confidence, kind="stable")
    else:
        gap = snapshot.cells[rows] - snapshot.goals[rows]
        priority = np.argsort(-np.abs(gap).max(axis=1), kind="stable")
    if push is not None:  # the pushers first, the highest priority first
        priority = priority[np.argsort(-push[priority], kind="stable")]
    return priority


class _JointMove:
    """The joint move :func:`safe_decode` builds: the moves chosen so far, and pushes."""

    def __init__(
        self,
        snapshot: TaskSnapshot,
        rows: np.ndarray,
        logits: np.ndarray,
        free: np.ndarray,
        margin_um: float,
    ) -> None:
        from oet_agents.shield import pair_limits

        self.snapshot, self.rows, self.logits, self.free = snapshot, rows, logits, free
        self.present = np.flatnonzero((snapshot.status == ACTIVE) | (snapshot.status == ARRIVED))
        self.start = cell_centres(snapshot.cells, snapshot.cell_um)
        self.end = self.start.copy()  # beads still to choose stand where they are
        self.limit = pair_limits(snapshot, margin_um)
        self.chosen = np.zeros(len(rows), dtype=np.int64)
        self.decided = np.zeros(len(rows), dtype=bool)
        self.slot = np.full(snapshot.n_agents, -1, dtype=np.int64)  # bead row -> agent row
        self.slot[rows] = np.arange(len(rows))

    def place_far(self) -> None:
        """Take the most likely move of every bead too far from the others to matter.

        A bead whose most likely move keeps, all along, r_s plus one diagonal step from
        where every other bead stands cannot conflict with any move of theirs, whoever
        decides first; :meth:`place` would take that move in any order, and the others'
        checks against it pass whether it has moved or not. So the joint move is the
        same, with fewer calls of :meth:`place`.
        """
        snap = self.snapshot
        top = self.logits.argmax(axis=1)
        ks = np.flatnonzero((top != 0) & np.isfinite(self.logits[np.arange(len(top)), top]))
        if not ks.size:
            return
        i = self.rows[ks]
        cells = snap.cells[i] + ACTION_DELTAS[top[ks]]
        h, w = snap.grid_shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
        ks, i, cells = ks[ok], i[ok], cells[ok]
        ok = self.free[snap.agent_types[i], cells[:, 0], cells[:, 1]]
        ks, i, cells = ks[ok], i[ok], cells[ok]
        if not ks.size:
            return
        to = cell_centres(cells, snap.cell_um)
        there = self.start[self.present]  # every other bead, standing
        d = min_distance_during_moves(self.start[i][:, None], to[:, None], there[None], there[None])
        slack = self.limit[i][:, self.present] + np.sqrt(2.0) * snap.cell_um
        far = np.all((d >= slack) | (self.present[None, :] == i[:, None]), axis=1)
        ks, i = ks[far], i[far]
        self.chosen[ks], self.decided[ks] = top[ks], True
        self.end[i] = to[far]

    def blocking(self, k: int, action: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Who blocks move ``action`` of bead ``k``, and where it ends; None: not a free cell.

        The blockers are the agent rows (-1: an arrived bead, or one not in this decoding)
        of the present beads the move comes within their pair's limit of, each bead at
        its chosen move's end if decided, else where it stands.
        """
        snap = self.snapshot
        i = int(self.rows[k])
        r, c = snap.cells[i] + ACTION_DELTAS[action]
        h, w = snap.grid_shape
        if not (0 <= r < h and 0 <= c < w) or not self.free[snap.agent_types[i], r, c]:
            return None
        to = cell_centres(np.array([[r, c]]), snap.cell_um)[0]
        others = self.present[self.present != i]
        d = min_distance_during_moves(self.start[i], to, self.start[others], self.end[others])
        return self.slot[others[d < self.limit[i, others]]], to

    def place(self, k: int, action: int, depth: int) -> bool:
        """Take move ``action`` for bead ``k`` if it is safe, pushing ``depth`` deep."""
        snap = self.snapshot
        found = self.blocking(k, action)
        if found is None:
            return False
        blocked, to = found
        i = int(self.rows[k])
        r, c = snap.cells[i] + ACTION_DELTAS[action]
        if blocked.size and (
            depth <= 0
            or np.any(blocked < 0)  # an arrived bead, or one not in this decoding
            or self.decided[blocked].any()
            or (r, c) == tuple(snap.goals[i])  # an arrival does not push
        ):
            return False
        saved = (self.end.copy(), self.chosen.copy(), self.decided.copy()) if blocked.size else None
        self.chosen[k], self.end[i], self.decided[k] = action, to, True
        for j in blocked.tolist():  # push: each must step out of the way
            if not self.decided[j] and not self._step_aside(j, depth - 1):
                assert saved is not None
                self.end[:], self.chosen[:], self.decided[:] = saved
                return False
        return True

    def _step_aside(self, j: int, depth: int) -> bool:
        """Move pushed bead ``j``: its best move other than staying and arriving."""
        here = self.snapshot.cells[self.rows[j]]
        goal = self.snapshot.goals[self.rows[j]]
        for a in np.argsort(-self.logits[j], kind="stable").tolist():
            if a == 0 or not np.isfinite(self.logits[j, a]):
                continue
            if np.array_equal(here + ACTION_DELTAS[a], goal):
                continue  # arriving could seal a goal off: a pushed bead steps aside
            if self.place(j, a, depth):
                return True
        return False


def _hold_sealing(
    snapshot: TaskSnapshot, actions: dict[AgentID, int], free: np.ndarray, margin_um: float
) -> tuple[dict[AgentID, int] | None, list[AgentID]]:
    """``actions`` with the arrivals that seal a goal off held back, and those arrivals.

    ``None`` instead of the actions where holding them back breaks a constraint.
    """
    from oet_agents.shield import violations

    sealing = _sealing_arrivals(snapshot, actions, free)
    if not sealing:
        return actions, []
    held = {a: (0 if a in sealing else v) for a, v in actions.items()}
    return (None if violations(snapshot, held, free, margin_um) else held), sealing


def _sealing_arrivals(
    snapshot: TaskSnapshot, actions: dict[AgentID, int], free: np.ndarray
) -> list[AgentID]:
    """The arrivals of ``actions`` that seal a goal off (empty if the move does not seal).

    When the joint move seals, all its arrivals are held and then let through one by one
    (in agent order) as long as the move with them does not seal, so one sealing arrival
    does not take the others with it.
    """
    from oet_agents.shield import sealing_arrivals

    key = (tuple(sorted(actions.items())), free.tobytes())
    last = _LAST_SEALING.get("last")
    if last is not None and last[0] is snapshot and last[1] == key:
        return list(last[2])  # the same question again this step (the policy's rules)
    if not sealing_arrivals(snapshot, actions, free):
        _LAST_SEALING["last"] = (snapshot, key, [])
        return []
    arrivals = sorted(a for a, v in actions.items() if _arrives(snapshot, a, v))
    held = {a: (0 if a in arrivals else v) for a, v in actions.items()}
    sealing = []
    for a in arrivals:
        trial = dict(held)
        trial[a] = actions[a]
        if sealing_arrivals(snapshot, trial, free):
            sealing.append(a)
        else:
            held = trial
    _LAST_SEALING["last"] = (snapshot, key, list(sealing))
    return sealing


#: :func:`_sealing_arrivals`'s last question and answer: the snapshot itself (held, so that
#: its id cannot be reused), the actions and free cells, and the sealing arrivals.
_LAST_SEALING: dict[str, tuple[TaskSnapshot, tuple, list[AgentID]]] = {}


def _arrives(snapshot: TaskSnapshot, agent: AgentID, action: int) -> bool:
    """Whether ``action`` ends ``agent``'s move on its goal."""
    i = snapshot.index(agent)
    return bool(action) and bool(
        np.array_equal(snapshot.cells[i] + ACTION_DELTAS[action], snapshot.goals[i])
    )


def detour_scores(
    snapshot: TaskSnapshot,
    agents: Sequence[AgentID],
    logits: np.ndarray,
    free: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
    wait_cost: float = 0.5,
    graphs: dict | None = None,
) -> np.ndarray:
    """Scores that order a stalled bead's moves along its shortest static path.

    Per bead: minus the cost (cells, √2 per diagonal) of the cheapest path to its goal
    around the static obstacles and the arrived beads (other active beads ignored: they
    move) after each move, plus the move's own cost, with the model's logits as the
    tie-break; moves the logits forbid get ``-inf``, waiting minus the path cost from where
    the bead stands plus ``wait_cost``. These are :func:`path_prior`'s scores (without
    yielding) with the tie-break; ``graphs`` is its cache.
    """
    logits = np.asarray(logits, dtype=np.float64)
    gate = logits.copy()
    gate[:, 0] = 0.0  # waiting is scored whatever the logits say of STOP
    out = path_prior(snapshot, agents, gate, free, wait_cost=wait_cost, graphs=graphs)
    top = logits.max(axis=1)
    prob = np.exp(logits - np.where(np.isfinite(top), top, 0)[:, None])
    out[:, 1:] += 1e-3 * prob[:, 1:]  # the model's preference breaks ties (-inf stays)
    if noise > 0 and rng is not None:
        out += noise * rng.gumbel(size=out.shape)
    return out


def path_prior(
    snapshot: TaskSnapshot,
    agents: Sequence[AgentID],
    logits: np.ndarray,
    free: np.ndarray | None = None,
    yield_cost: float = 0.0,
    horizon: int = 6,
    margin_um: float = 1.0,
    wait_cost: float = 0.5,
    graphs: dict | None = None,
    arrival_cost: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Every move's static shortest-path score, with a cost for standing in the way.

    Per bead and move: minus the cost of the move plus that of the cheapest path from its
    end to the goal around the static obstacles and the arrived beads (cells, √2 per
    diagonal; waiting costs ``wait_cost``), ``-inf`` where the logits forbid the move or the
    goal is out of reach from its cell. With ``yield_cost > 0`` a move also costs
    ``yield_cost`` for every bead with further to go (a longer static path; ties: the
    earlier row) whose shortest path it ends within that pair's r_s + ``margin_um`` of:
    within the path's first ``horizon`` cells, or anywhere along it for a move that
    arrives (an arrived bead stays for good, so a goal on another bead's way is better
    reached after that bead has passed). With ``arrival_cost`` > 0 a move that arrives
    also costs ``arrival_cost`` times the lengthening of the other active beads' shortest
    paths that the arrived bead, a static obstacle from then on, would cause (a bead
    whose goal lies on others' way then arrives after them; a bead cut off counts
    :data:`CUT_OFF_CELLS`); one weight per bead (an array) weighs each bead's own
    arrivals.

    ``graphs`` is an optional cache (a dict the caller keeps between steps) of the move
    graphs and their distance fields per bead type and free mask; the free masks change
    only when a bead arrives, so a policy that keeps it computes the fields once per goal
    and arrival.
    """
    from oet_agents.shield import pair_limits

    if free is None:
        free = free_cells(snapshot)
    logits = np.asarray(logits, dtype=np.float64)
    n = len(agents)
    out = np.full_like(logits, -np.inf)
    w = snapshot.grid_shape[1]
    cache = graphs if graphs is not None else {}
    rows = np.array([snapshot.index(a) for a in agents], dtype=np.int64)
    cells = snapshot.cells[rows, 0] * w + snapshot.cells[rows, 1]
    nxt_cells = np.repeat(snapshot.cells[rows][:, None, :], len(ACTION_DELTAS), axis=1)
    remaining = np.full(n, np.inf)
    paths: list[list[int]] = []
    types = snapshot.agent_types[rows]
    goals = snapshot.goals[rows, 0] * w + snapshot.goals[rows, 1]
    weights = np.broadcast_to(np.asarray(arrival_cost, dtype=np.float64), (n,))
    if not np.all(weights >= 0):
        raise ValueError(f"path_prior: arrival_cost must be >= 0, got {arrival_cost!r}")
    arrivals = weights > 0
    with_paths = yield_cost > 0 or bool(arrivals.any())
    per_type = {int(t): _graph(cache, free, int(t)) for t in np.unique(types)}
    for t, (graph, fields) in per_type.items():  # the new fields of a type in one go
        _add_fields(graph, fields, {int(g) for g in goals[types == t]}, descent=with_paths)
    costs = {t: graph.move_costs(wait_cost) for t, (graph, _) in per_type.items()}
    moves = np.zeros(out.shape, dtype=bool)  # the moves with a finite score
    for k in range(n):
        graph, fields = per_type[int(types[k])]
        dist, descent = fields[int(goals[k])]
        u = int(cells[k])
        v = graph.nbr[u]
        ok = (v >= 0) & np.isfinite(logits[k]) & np.isfinite(dist[np.maximum(v, 0)])
        out[k, ok] = -(dist[v[ok]] + costs[int(types[k])][ok])
        moves[k] = ok
        remaining[k] = dist[u]
        paths.append(_descend(dist, descent, u) if with_paths else [])
    # graph.nbr follows ACTION_DELTAS: a move's cell is the bead's plus its delta
    nxt_cells = np.where(moves[:, :, None], nxt_cells + ACTION_DELTAS[None], nxt_cells)
    arrive = np.all(nxt_cells == snapshot.goals[rows][:, None, :], axis=2)  # (n, 9)
    if arrivals.any() and n > 1:
        out -= weights[:, None] * _arrival_costs(
            snapshot, cells, goals, types, arrive & arrivals[:, None], free, cache, paths,
            remaining,
        )  # fmt: skip
    if yield_cost <= 0 or n < 2:
        return out
    limit = pair_limits(snapshot, margin_um)
    owner = np.concatenate([np.full(len(p), j) for j, p in enumerate(paths)]).astype(np.int64)
    if not owner.size:
        return out
    order = np.concatenate([np.arange(len(p)) for p in paths])
    flat = np.concatenate([np.asarray(p, dtype=np.int64) for p in paths])
    path_rc = np.stack(np.divmod(flat, w), axis=1)
    rem, mine = remaining[owner][None, :], remaining[:, None]
    ahead = (rem > mine) | ((rem == mine) & (owner < np.arange(n)[:, None]))  # (n, L)
    # limit², in cells², between bead k and the owner of path cell l: (n, L)
    reach2 = (limit[rows[:, None], rows[owner][None, :]] / snapshot.cell_um) ** 2
    hits = np.zeros((n, len(ACTION_DELTAS), n), dtype=bool)
    # Move m of bead k ends within r_s of cell l of the path of bead owner[l]: every move
    # against the paths' first ``horizon`` cells, the arriving moves against the rest.
    # Squared distances in whole cells, so the test is exact integer arithmetic.
    first = np.flatnonzero(order < horizon)
    d_row = nxt_cells[:, :, 0, None] - path_rc[first, 0]  # (n, 9, H)
    d_col = nxt_cells[:, :, 1, None] - path_rc[first, 1]
    near = d_row * d_row + d_col * d_col < reach2[:, first][:, None, :]
    near &= ahead[:, first][:, None, :]
    bead, move, col = np.nonzero(near)
    hits[bead, move, owner[first][col]] = True
    later = np.flatnonzero(order >= horizon)
    bead, move = np.nonzero(arrive)
    if later.size and bead.size:
        ends = nxt_cells[bead, move]  # (A, 2)
        d_row = ends[:, 0, None] - path_rc[later, 0]  # (A, R)
        d_col = ends[:, 1, None] - path_rc[later, 1]
        near = (d_row * d_row + d_col * d_col < reach2[bead][:, later]) & ahead[bead][:, later]
        pair, col = np.nonzero(near)
        hits[bead[pair], move[pair], owner[later][col]] = True
    return out - yield_cost * hits.sum(axis=2)


#: What :func:`path_prior`'s ``arrival_cost`` counts for a bead the arrival cuts off.
CUT_OFF_CELLS = 100.0


def _arrival_costs(
    snapshot: TaskSnapshot,
    cells: np.ndarray,
    goals: np.ndarray,
    types: np.ndarray,
    arrive: np.ndarray,
    free: np.ndarray,
    cache: dict,
    paths: list[list[int]],
    remaining: np.ndarray,
) -> np.ndarray:
    """``(n, 9)``: per arriving move (``arrive``), how much longer the others' paths get.

    Only beads whose path (their cell included) passes where the arrived bead would
    block them (:func:`oet_agents.mapf.problem.arrived_footprint`, as the free cells of
    the next step will) can get longer; their distances are recomputed on the free mask
    with the arrival added (its graphs go into ``cache``: when the bead does arrive they
    are reused).
    """
    n = len(cells)
    out = np.zeros(arrive.shape)
    arriving = np.flatnonzero(arrive.any(axis=1))
    if not arriving.size:
        return out
    # per bead, the cells of its way (its cell, then its path), all in one flat array
    ways = [np.asarray([int(cells[j]), *paths[j]], dtype=np.int64) for j in range(n)]
    flat = np.concatenate(ways)
    owner = np.repeat(np.arange(n), [len(x) for x in ways])
    reach = np.isfinite(remaining)
    for k in arriving.tolist():
        blocked = _footprint(snapshot, int(goals[k]), int(types[k]), cache)
        # beads whose way the arrived bead would block (k itself and beads cut off already
        # aside): only their paths can get longer
        hit = blocked[types[owner], flat]
        crossed = np.zeros(n, dtype=bool)
        crossed[owner[hit]] = True
        crossed[k] = False
        beads = [(int(types[j]), int(goals[j]), int(cells[j]), float(remaining[j]))
                 for j in np.flatnonzero(crossed & reach).tolist()]  # fmt: skip
        out[k, arrive[k]] = sum(_longer_paths(blocked, free, cache, beads), 0.0)
    return out


def _longer_paths(
    blocked: np.ndarray, free: np.ndarray, cache: dict, beads: list[tuple[int, int, int, float]]
) -> list[float]:
    """Per bead ``(type, goal, cell, distance now)``: how much longer its path gets.

    Around ``blocked``, an arrived footprint (:func:`_footprint`): the distances are
    recomputed on ``free`` less it (its graphs go into ``cache``), :data:`CUT_OFF_CELLS`
    for a bead it cuts off.
    """
    out: list[float] = []
    if not beads:
        return out
    after = free & ~blocked.reshape(free.shape)
    for t, goal, cell, before in beads:
        graph, fields = _graph(cache, after, t)
        _add_fields(graph, fields, {goal})
        d = fields[goal][0][cell]
        out.append(CUT_OFF_CELLS if not np.isfinite(d) else max(float(d - before), 0.0))
    return out


def arrival_lengthening(
    snapshot: TaskSnapshot,
    agent: AgentID,
    free: np.ndarray,
    graphs: dict | None = None,
    paths: dict | None = None,
) -> dict[AgentID, float]:
    """How much longer the other active beads' static paths get if ``agent`` arrives now.

    ``agent`` stands fixed on its goal from then on, a static obstacle
    (:func:`oet_agents.mapf.problem.arrived_footprint`, as the free cells of the next
    step will have it). Per active bead whose shortest static path (:func:`static_path`,
    its cell included) passes where ``agent`` would block it: the extra cells of its
    shortest path around it (:data:`CUT_OFF_CELLS` for a bead it would cut off). Beads
    whose goal is out of reach already are left out. ``graphs`` as in :func:`path_prior`;
    ``paths``, an optional dict a caller keeps for this snapshot, keeps the active beads'
    static paths for the next bead asked about.
    """
    cache = graphs if graphs is not None else {}
    i = snapshot.index(agent)
    w = snapshot.grid_shape[1]
    goal = int(snapshot.goals[i, 0]) * w + int(snapshot.goals[i, 1])
    blocked = _footprint(snapshot, goal, int(snapshot.agent_types[i]), cache)
    ways = None if paths is None else paths.get("ways")
    if ways is None:  # every active bead's path, in one flat array of cells
        rows = np.flatnonzero(snapshot.status == ACTIVE)
        each = [static_path(snapshot, snapshot.agent_ids[j], free, cache) for j in rows.tolist()]
        flat = np.concatenate([p[:, 0] * w + p[:, 1] for p in each])
        ways = (flat, np.repeat(rows, [len(p) for p in each]))
        if paths is not None:
            paths["ways"] = ways
    flat, owner = ways
    crossed = np.unique(owner[blocked[snapshot.agent_types[owner], flat]])
    ids, beads = [], []
    for j in crossed[crossed != i].tolist():
        t = int(snapshot.agent_types[j])
        g = int(snapshot.goals[j, 0]) * w + int(snapshot.goals[j, 1])
        u = int(snapshot.cells[j, 0]) * w + int(snapshot.cells[j, 1])
        before = float(_graph(cache, free, t)[1][g][0][u])
        if np.isfinite(before):  # beads already cut off are left out
            ids.append(snapshot.agent_ids[j])
            beads.append((t, g, u, before))
    return dict(zip(ids, _longer_paths(blocked, free, cache, beads), strict=True))


def _footprint(snapshot: TaskSnapshot, goal: int, kind: int, cache: dict) -> np.ndarray:
    """``(T, H * W)``: the arrived footprint of a bead of type ``kind`` at flat cell ``goal``.

    :func:`~oet_agents.mapf.problem.arrived_footprint`, kept in ``cache`` (it depends only
    on the grid and the safe distances; all footprints under one key, so that they take
    one of the graph cache's places).
    """
    from oet_agents.mapf.problem import arrived_footprint

    kept = cache.setdefault(("footprints",), {})
    key = (goal, kind, snapshot.grid_shape, snapshot.safe_distances.tobytes())
    hit = kept.get(key)
    if hit is None:
        cell = np.array(divmod(goal, snapshot.grid_shape[1]))
        hit = arrived_footprint(snapshot, cell, kind).reshape(len(snapshot.safe_distances), -1)
        kept[key] = hit
    return hit


def _add_fields(graph: Any, fields: dict, goals: set[int], descent: bool = False) -> None:
    """Add the distance field of each new goal to ``fields``, with ``descent`` its steepest descent.

    ``fields[goal]`` is ``(distances, descent)``, the descent None until asked for (only
    the paths need it, and it costs as much as the field).
    """
    todo = sorted(goals - set(fields))
    if todo:
        graph.prefetch(todo)
        for g in todo:
            fields[g] = (graph.distances_to(g), None)
    todo = sorted(g for g in goals if fields[g][1] is None) if descent else []
    if not todo:
        return
    dist_all = np.stack([fields[g][0] for g in todo])  # (G, cells)
    nbr = graph.nbr[:, 1:]
    step = np.where(nbr >= 0, dist_all[:, np.maximum(nbr, 0)] + graph.move_costs(0)[1:], np.inf)
    descent_all = nbr[np.arange(graph.n_cells)[None, :], np.argmin(step, axis=2)]
    for g, d, desc in zip(todo, dist_all, descent_all.tolist(), strict=True):
        fields[g] = (d, desc)


def static_path(
    snapshot: TaskSnapshot, agent: AgentID, free: np.ndarray, graphs: dict | None = None
) -> np.ndarray:
    """``(L, 2)`` cells of ``agent``'s shortest static path, its own cell first.

    Around the static obstacles and the arrived beads (:func:`path_prior`'s fields, other
    active beads ignored); just its cell when the goal is out of reach.
    """
    i = snapshot.index(agent)
    w = snapshot.grid_shape[1]
    dist, descent = _goal_field(snapshot, agent, free, graphs, descent=True)
    u = int(snapshot.cells[i, 0]) * w + int(snapshot.cells[i, 1])
    path = [u, *_descend(dist, descent, u)]
    return np.stack(np.divmod(np.asarray(path, dtype=np.int64), w), axis=1)


def _descend(dist: np.ndarray, descent: list[int], u: int) -> list[int]:
    """The cells after ``u`` along the steepest descent of ``dist`` to the goal.

    Empty when the goal is out of reach from ``u`` or ``u`` is the goal.
    """
    path: list[int] = []
    if np.isfinite(dist[u]):
        for _ in range(len(descent)):
            if dist[u] <= 0:
                break
            u = descent[u]
            path.append(u)
    return path


def near_path(
    snapshot: TaskSnapshot,
    agent: AgentID,
    other: AgentID,
    cells: np.ndarray,
    other_path: np.ndarray,
    margin_um: float = 1.0,
) -> bool:
    """Whether ``agent`` at one of ``cells`` would come inside r_s of ``other_path``.

    ``cells``: ``(2,)`` or ``(K, 2)``; "inside" is closer than r_s + ``margin_um`` to a
    cell of ``other_path`` (``other``'s path; :func:`give_way_scores`' siding test).
    """
    from oet_agents.shield import pair_limits

    i, j = snapshot.index(agent), snapshot.index(other)
    reach2 = (pair_limits(snapshot, margin_um)[i, j] / snapshot.cell_um) ** 2
    at = np.asarray(cells).reshape(-1, 2)
    gap = np.asarray(other_path)[None, :, :] - at[:, None, :]
    return bool(((gap**2).sum(axis=2) < reach2).any())


def keep_clear(
    snapshot: TaskSnapshot,
    chosen: dict[AgentID, int],
    ruled: Sequence[AgentID],
    free: np.ndarray | None = None,
    margin_um: float = 1.0,
) -> dict[AgentID, int]:
    """``chosen`` with each move of ``ruled`` that conflicts turned into STOP.

    A move of a bead in ``ruled`` (in that order) conflicts when the joint move ``chosen``
    (the beads not in it stand) breaks a constraint with it
    (:func:`oet_agents.shield.violations`, r_s + ``margin_um`` between active beads;
    ``free`` as there). For the moves a rule chose rather than the model (``make_way``):
    a rule should not walk into the beads it steps around.
    """
    from oet_agents.shield import violations

    out = dict(chosen)
    for a in ruled:
        if out.get(a, 0) != 0 and a in violations(snapshot, out, free, margin_um):
            out[a] = 0
    return out


def give_way_scores(
    snapshot: TaskSnapshot,
    agent: AgentID,
    other: AgentID,
    other_path: np.ndarray,
    free: np.ndarray,
    margin_um: float = 1.0,
    wait_cost: float = 0.5,
    goal_dist: np.ndarray | None = None,
    goal_weight: float = 0.0,
) -> np.ndarray:
    """``(9,)`` scores that take ``agent`` off ``other``'s way, to the nearest siding.

    A siding is a cell ``agent``'s type may occupy that keeps r_s + ``margin_um`` from
    every cell of ``other_path`` (``other``'s cell first). Per move: minus the cost of the
    cheapest path from its end to a siding plus the move's own cost (waiting:
    ``wait_cost`` at a siding, 2 cells elsewhere, so that the bead keeps going), over the
    cells that keep that distance from ``other``'s cell (the bead cannot pass through
    it); ``-inf`` where no siding is in reach.

    With ``goal_weight`` > 0 and ``goal_dist`` (``(H * W,)``, each cell's static distance
    to ``agent``'s goal, :func:`goal_distances`), a siding also costs ``goal_weight``
    times its distance to the goal (less the smallest over the sidings), so that the bead
    steps aside toward its goal rather than to the nearest siding (``goal_weight`` 1: the
    shortest way to its goal through a siding). Sidings that cannot reach the goal are
    left out, unless none can.
    """
    from scipy.sparse.csgraph import dijkstra

    from oet_agents.mapf.lowlevel import GridGraph
    from oet_agents.shield import pair_limits

    i, j = snapshot.index(agent), snapshot.index(other)
    h, w = snapshot.grid_shape
    reach2 = (pair_limits(snapshot, margin_um)[i, j] / snapshot.cell_um) ** 2
    rr, cc = np.divmod(np.arange(h * w), w)
    cells = np.stack([rr, cc], axis=1)
    gap = cells[:, None, :] - np.asarray(other_path)[None, :, :]
    clear = ((gap**2).sum(axis=2) >= reach2).all(axis=1)  # off the whole path
    around = ((cells - snapshot.cells[j]) ** 2).sum(axis=1) >= reach2  # not through other
    mask = free[int(snapshot.agent_types[i])].reshape(-1) & around
    here = int(snapshot.cells[i, 0]) * w + int(snapshot.cells[i, 1])
    mask[here] = True  # where it stands, even if inside other's r_s
    graph = GridGraph(mask.reshape(h, w), 8, float(np.sqrt(2.0)))
    sidings = np.flatnonzero(mask & clear)
    out = np.full(len(ACTION_DELTAS), -np.inf)
    if not sidings.size:
        return out
    at_siding = bool(clear[here])  # (mask[here] is set above)
    g = None
    if goal_weight > 0 and goal_dist is not None:
        g = np.asarray(goal_dist, dtype=float)[sidings]
        if not np.isfinite(g).any():
            g = None
    if g is None:
        dist = dijkstra(graph._reverse, directed=True, indices=sidings, min_only=True)
    else:
        # A source joined to every siding s by goal_weight * (its goal distance): the
        # distance from a cell is then min_s (way to s + goal_weight * goal distance of s).
        from scipy.sparse import csr_matrix, hstack, vstack

        n = h * w
        keep = np.isfinite(g)
        cost = goal_weight * (g[keep] - g[keep].min()) + 1e-9  # > 0: a stored edge
        src = csr_matrix((cost, (np.zeros(keep.sum(), dtype=np.int64), sidings[keep])),
                         shape=(1, n))  # fmt: skip
        aug = vstack(
            [hstack([graph._reverse, csr_matrix((n, 1))]), hstack([src, csr_matrix((1, 1))])],
            format="csr",
        )
        dist = dijkstra(aug, directed=True, indices=n)[:n]
    v = graph.nbr[here]
    ok = (v >= 0) & np.isfinite(dist[np.maximum(v, 0)])
    out[ok] = -(dist[v[ok]] + graph.move_costs(wait_cost)[ok])
    if not at_siding:  # away from a siding, waiting costs more than any one move
        out[0] = -(dist[here] + 2.0)
    return out


def goal_distances(
    snapshot: TaskSnapshot, agent: AgentID, free: np.ndarray, graphs: dict | None = None
) -> np.ndarray:
    """``(H * W,)`` static distances (cells) from each cell to ``agent``'s goal."""
    return _goal_field(snapshot, agent, free, graphs)[0]


def _goal_field(
    snapshot: TaskSnapshot,
    agent: AgentID,
    free: np.ndarray,
    graphs: dict | None,
    descent: bool = False,
) -> tuple[np.ndarray, Any]:
    """The cached ``(distances, descent)`` field of ``agent``'s goal (:func:`_add_fields`)."""
    i = snapshot.index(agent)
    w = snapshot.grid_shape[1]
    graph, fields = _graph(graphs if graphs is not None else {}, free, int(snapshot.agent_types[i]))
    goal = int(snapshot.goals[i, 0]) * w + int(snapshot.goals[i, 1])
    _add_fields(graph, fields, {goal}, descent=descent)
    return fields[goal]


def _graph(cache: dict, free: np.ndarray, t: int) -> tuple[Any, dict]:
    """The cached move graph of type ``t`` on ``free[t]`` and its distance fields."""
    from oet_agents.mapf.lowlevel import GridGraph

    key = (t, free[t].tobytes())
    hit = cache.pop(key, None)  # re-inserted last: the dict is kept in order of use
    if hit is None:
        hit = (GridGraph(free[t], 8, float(np.sqrt(2.0))), {})
        while len(cache) >= GRAPH_CACHE_SIZE:  # masks of past and tried arrivals
            cache.pop(next(iter(cache)))  # the least recently used
    cache[key] = hit
    return hit


#: How many move graphs (per type and free mask) :func:`path_prior`'s cache keeps.
GRAPH_CACHE_SIZE = 64


def shortest_moves(
    snapshot: TaskSnapshot,
    agents: Sequence[AgentID],
    free: np.ndarray,
    graphs: dict | None = None,
) -> np.ndarray:
    """``(len(agents), 9)``: the moves along a shortest static path to each bead's goal.

    Around the static obstacles and the arrived beads (:func:`path_prior`'s fields, other
    active beads ignored): a move is on one when its cost plus the rest of the way from
    its cell is the way from the bead's cell (cells, √2 per diagonal). STOP always is, and
    so is every move of a bead whose goal is out of reach. ``graphs`` as in
    :func:`path_prior`.
    """
    cache = graphs if graphs is not None else {}
    rows = np.array([snapshot.index(a) for a in agents], dtype=np.int64)
    out = np.ones((len(rows), len(ACTION_DELTAS)), dtype=bool)
    if not len(rows):
        return out
    w = snapshot.grid_shape[1]
    cells = snapshot.cells[rows, 0] * w + snapshot.cells[rows, 1]
    goals = snapshot.goals[rows, 0] * w + snapshot.goals[rows, 1]
    types = snapshot.agent_types[rows]
    for t in np.unique(types).tolist():
        graph, fields = _graph(cache, free, int(t))
        sel = np.flatnonzero(types == t)
        _add_fields(graph, fields, {int(g) for g in goals[sel]})
        dist = np.stack([fields[int(g)][0] for g in goals[sel]])  # (m, cells)
        here = dist[np.arange(len(sel)), cells[sel]]
        nbr = graph.nbr[cells[sel]]  # (m, 9), the move's cell or -1; STOP: the cell
        ahead = np.take_along_axis(dist, np.maximum(nbr, 0), axis=1) + graph.move_costs(0.0)
        on = (nbr >= 0) & (ahead <= here[:, None] + 1e-9)
        on[:, 0] = True
        on[~np.isfinite(here)] = True
        out[sel] = on
    return out


def route_moves(
    snapshot: TaskSnapshot,
    agent: AgentID,
    free: np.ndarray,
    margin_um: float = 1.0,
    graphs: dict | None = None,
) -> np.ndarray | None:
    """``(9,)``: the moves along a shortest path to ``agent``'s goal around the others.

    The path keeps r_s + ``margin_um`` (:func:`~oet_agents.shield.pair_limits`) from the
    cell of every other active bead, as they stand, besides the static obstacles and the
    arrived beads of ``free``; STOP is always in. None where no such path reaches the goal
    (the beads as they stand wall it off). ``graphs`` as in :func:`path_prior`: the
    static move graph is reused, without the moves into the cells the others block.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from oet_agents.shield import pair_limits

    i = snapshot.index(agent)
    h, w = snapshot.grid_shape
    graph, _ = _graph(graphs if graphs is not None else {}, free, int(snapshot.agent_types[i]))
    mask = free[int(snapshot.agent_types[i])].copy()
    others = np.flatnonzero(snapshot.status == ACTIVE)
    others = others[others != i]
    if others.size:
        reach = pair_limits(snapshot, margin_um)[i, others] / snapshot.cell_um
        k = int(np.ceil(reach.max()))
        dr, dc = (x.reshape(-1) for x in np.mgrid[-k : k + 1, -k : k + 1])
        near = dr[None, :] ** 2 + dc[None, :] ** 2 < (reach**2)[:, None]  # (others, offsets)
        rows = snapshot.cells[others, 0][:, None] + dr[None, :]
        cols = snapshot.cells[others, 1][:, None] + dc[None, :]
        near &= (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        mask[rows[near], cols[near]] = False
    mask = mask.reshape(-1)
    here = int(snapshot.cells[i, 0]) * w + int(snapshot.cells[i, 1])
    goal = int(snapshot.goals[i, 0]) * w + int(snapshot.goals[i, 1])
    mask[here] = True  # where it stands, even if inside another's r_s
    if not mask[goal]:
        return None
    # the static graph's reversed moves (row: the cell moved into) into open cells only
    rev = graph._reverse
    counts = np.diff(rev.indptr)
    kept = np.repeat(mask, counts)
    indptr = np.concatenate([[0], np.cumsum(np.where(mask, counts, 0))])
    sub = csr_matrix((rev.data[kept], rev.indices[kept], indptr), shape=rev.shape)
    dist = dijkstra(sub, directed=True, indices=goal)
    if not np.isfinite(dist[here]):
        return None
    v = graph.nbr[here]
    ok = (v >= 0) & mask[np.maximum(v, 0)]
    ahead = np.where(ok, dist[np.maximum(v, 0)], np.inf) + graph.move_costs(0.0)
    out = ok & (ahead <= dist[here] + 1e-9)
    out[0] = True
    return out


def progress_blocked(
    snapshot: TaskSnapshot,
    agents: Sequence[AgentID],
    progress: np.ndarray,
    free: np.ndarray,
    margin_um: float = 1.0,
) -> np.ndarray:
    """Per bead: whether none of its ``progress`` moves is open with the others standing.

    ``progress`` is ``(len(agents), 9)``, True for the moves to consider (STOP ignored). A
    move is open when :func:`safe_decode` would take it with every other bead that is
    present standing where it is: its cell is free for the bead's type, and the trap
    keeps r_s + ``margin_um`` from theirs during the move.
    """
    rows = np.array([snapshot.index(a) for a in agents], dtype=np.int64)
    move = _JointMove(snapshot, rows, np.zeros((len(rows), len(ACTION_DELTAS))), free, margin_um)
    out = np.ones(len(agents), dtype=bool)
    for k in range(len(agents)):
        for m in (np.flatnonzero(progress[k, 1:]) + 1).tolist():
            found = move.blocking(k, m)
            if found is not None and not found[0].size:
                out[k] = False
                break
    return out
