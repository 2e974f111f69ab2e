"""The compiled (numba) space-time A* / focal search of :mod:`oet_agents.mapf.lowlevel`.

Same algorithm and tie-breaking as the readable reference
:func:`oet_agents.mapf.lowlevel.search_reference` (the tests check they agree), on dense
arrays:

* ``nbr[u, a]``: the cell that action ``a`` (index into the action table; 0 = wait) leads
  to from ``u``, or -1; ``mcost[a]``: its cost;
* ``mlen[a]``: the Euclidean length of action ``a``, ``he[v]``: the octile distance from
  ``v`` to the goal — the last tie-break, towards the straighter of equal paths;
* ``vforb[t, v]``: ``v`` forbidden at time ``t``; ``eforb[t, u, a]``: action ``a`` from
  ``u`` forbidden from ``t`` to ``t + 1``; ``cat[t, v]``: conflict counts. The last layer
  of each holds for every later time.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np

INF = np.inf


@numba.njit(cache=True)
def _grow(a: np.ndarray, n: int) -> np.ndarray:
    out = np.empty(max(n, 2 * len(a)), dtype=a.dtype)
    out[: len(a)] = a
    return out


@numba.njit(cache=True)
def search_kernel(  # noqa: C901 - one compiled loop
    nbr: np.ndarray,
    mcost: np.ndarray,
    mlen: np.ndarray,
    hv: np.ndarray,
    he: np.ndarray,
    start: int,
    goal: int,
    vforb: np.ndarray,
    eforb: np.ndarray,
    use_edge: bool,
    cat: np.ndarray,
    use_cat: bool,
    goal_last: int,
    goal_block: int,
    w: float,
    node_limit: int,
) -> tuple[int, np.ndarray, float, float, int, int]:
    """The search; returns ``(status, cells, cost, lower_bound, conflicts, expanded)``.

    Status 0 = found, 1 = no path, 2 = node limit.
    """
    nc, na = nbr.shape
    pv = vforb.shape[0] - 1
    pe = eforb.shape[0] - 1
    pc = cat.shape[0] - 1
    collapse = max(max(pv, pe), max(pc, goal_last + 1))
    best_g = np.full((collapse + 1, nc), INF)
    best_c = np.zeros((collapse + 1, nc), dtype=np.int64)
    best_l = np.zeros((collapse + 1, nc), dtype=np.float64)
    cap = 1024
    n_cell = np.empty(cap, dtype=np.int64)
    n_t = np.empty(cap, dtype=np.int64)
    n_g = np.empty(cap, dtype=np.float64)
    n_c = np.empty(cap, dtype=np.int64)
    n_l = np.empty(cap, dtype=np.float64)
    n_par = np.empty(cap, dtype=np.int64)
    closed = np.zeros(cap, dtype=np.bool_)
    n_cell[0], n_t[0], n_g[0], n_c[0], n_l[0], n_par[0] = start, 0, 0.0, 0, 0.0, -1
    n_nodes = 1
    best_g[0, start] = 0.0
    h0 = hv[start]
    focal = w > 1.0
    e0 = he[start]
    if focal:
        heap = [(0.0, h0, e0, 0, 0)]
    else:
        heap = [(h0, 0.0, e0, 0, 0)]
    fheap = [(h0, 0)]
    wait_heap = [(h0, 0)]
    wait_heap.pop()
    f_min = h0
    bound = w * f_min + 1e-9
    expanded = 0
    empty = np.empty(0, dtype=np.int64)
    while True:
        if focal:
            while len(fheap) > 0 and closed[fheap[0][1]]:
                heapq.heappop(fheap)
            if len(fheap) == 0:
                break
            if fheap[0][0] > f_min:
                f_min = fheap[0][0]
                bound = w * f_min + 1e-9
                while len(wait_heap) > 0 and wait_heap[0][0] <= bound:
                    f, k = heapq.heappop(wait_heap)
                    if not closed[k]:
                        heapq.heappush(heap, (float(n_c[k]), f, n_l[k] + he[n_cell[k]], -n_t[k], k))
            if len(heap) == 0:
                break
            item = heapq.heappop(heap)
            node = item[4]
            f = item[1]
            if closed[node]:
                continue
            closed[node] = True
        else:
            if len(heap) == 0:
                break
            item = heapq.heappop(heap)
            node = item[4]
            f = item[0]
        cell = n_cell[node]
        t = n_t[node]
        g = n_g[node]
        c0 = n_c[node]
        l0 = n_l[node]
        if cell == goal and t > goal_last:
            length = 0
            k = node
            while k >= 0:
                length += 1
                k = n_par[k]
            cells = np.empty(length, dtype=np.int64)
            k = node
            for i in range(length - 1, -1, -1):
                cells[i] = n_cell[k]
                k = n_par[k]
            lb = f_min if focal else f
            return 0, cells, g, min(lb, g), c0, expanded
        tk = t if t < collapse else collapse
        bg = best_g[tk, cell]
        if bg < g - 1e-9 or (
            bg <= g + 1e-9
            and (best_c[tk, cell] < c0 or (best_c[tk, cell] == c0 and best_l[tk, cell] < l0 - 1e-9))
        ):
            continue
        expanded += 1
        if expanded > node_limit:
            return 2, empty, 0.0, 0.0, 0, expanded
        t1 = t + 1
        tk1 = t1 if t1 < collapse else collapse
        tv = t1 if t1 < pv else pv
        te = t if t < pe else pe
        tcat = t1 if t1 < pc else pc
        for a in range(na):
            v = nbr[cell, a]
            if v < 0:
                continue
            if vforb[tv, v]:
                continue
            if use_edge and eforb[te, cell, a]:
                continue
            if v == goal and t1 <= goal_block:
                continue
            hv1 = hv[v]
            if hv1 == INF:
                continue
            g1 = g + mcost[a]
            c1 = c0 + cat[tcat, v] if use_cat else c0
            l1 = l0 + mlen[a]
            pg = best_g[tk1, v]
            if pg < g1 - 1e-9 or (
                pg <= g1 + 1e-9
                and (best_c[tk1, v] < c1 or (best_c[tk1, v] == c1 and best_l[tk1, v] <= l1 + 1e-9))
            ):
                continue
            best_g[tk1, v] = g1
            best_c[tk1, v] = c1
            best_l[tk1, v] = l1
            if n_nodes == len(n_cell):
                n_cell = _grow(n_cell, n_nodes + 1)
                n_t = _grow(n_t, n_nodes + 1)
                n_g = _grow(n_g, n_nodes + 1)
                n_c = _grow(n_c, n_nodes + 1)
                n_l = _grow(n_l, n_nodes + 1)
                n_par = _grow(n_par, n_nodes + 1)
                closed = _grow(closed, n_nodes + 1)
            idx = n_nodes
            n_nodes += 1
            n_cell[idx], n_t[idx], n_g[idx], n_c[idx], n_par[idx] = v, t1, g1, c1, node
            n_l[idx] = l1
            e1 = l1 + he[v]
            closed[idx] = False
            f1 = g1 + hv1
            if focal:
                heapq.heappush(fheap, (f1, idx))
                if f1 <= bound:
                    heapq.heappush(heap, (float(c1), f1, e1, -t1, idx))
                else:
                    heapq.heappush(wait_heap, (f1, idx))
            else:
                heapq.heappush(heap, (f1, float(c1), e1, -t1, idx))
    return 1, empty, 0.0, 0.0, 0, expanded


_WARM = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel once, outside any solver's clock."""
    global _WARM
    if _WARM:
        return
    nbr = np.array([[0, 1], [1, 0]], dtype=np.int64)
    mcost = np.ones(2)
    hv = np.array([1.0, 0.0])
    he = np.array([1.0, 0.0])
    vforb = np.zeros((1, 2), dtype=np.bool_)
    eforb = np.zeros((1, 1, 1), dtype=np.bool_)
    cat = np.zeros((1, 1), dtype=np.int64)
    cat_kernel(np.zeros((1, 1, 2), dtype=np.int64), np.ones(1), 2, 1)
    for w in (1.0, 1.5):
        search_kernel(
            nbr, mcost, mcost, hv, he, 0, 1, vforb, eforb, False, cat, False, -1, -1, w, 10
        )
    _WARM = True


@numba.njit(cache=True)
def cat_kernel(positions: np.ndarray, radii: np.ndarray, h: int, w: int) -> np.ndarray:
    """``(L, h * w)`` counts of the footprints (radius ``radii[k]``) of ``positions[k, t]``."""
    m, length = positions.shape[0], positions.shape[1]
    out = np.zeros((length, h * w), dtype=np.int64)
    for k in range(m):
        r = radii[k]
        r2 = r * r
        reach = int(np.ceil(r))
        for t in range(length):
            pr, pc = positions[k, t, 0], positions[k, t, 1]
            for dr in range(-reach, reach + 1):
                rr = pr + dr
                if rr < 0 or rr >= h:
                    continue
                for dc in range(-reach, reach + 1):
                    cc = pc + dc
                    if cc < 0 or cc >= w or dr * dr + dc * dc >= r2:
                        continue
                    out[t, rr * w + cc] += 1
    return out
