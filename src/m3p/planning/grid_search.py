"""Dijkstra on the 8-connected free grid, compiled, stopping once its goals are settled.

M3P searches from each planned mode to that mode's targets, which lie within the neighbourhood
radius. scipy's Dijkstra over the grid's CSR matrix, bounded by a distance limit, settles every
cell out to the limit (twice the farthest goal's straight-line distance plus a metre): on a
building-scale floor 64 such searches took a third of a replan. This search settles cells in
order of distance and stops as soon as the last reachable goal is settled, so it visits the disc
out to the farthest goal's path distance, and it reads the grid's mask directly (no graph).

It gives scipy's distances to the cells it settles (the same edge lengths, the same sums along
the same shortest path's edges, up to ties); where two shortest paths tie, it may keep the other
one. Without numba the planner keeps scipy's bounded search (:class:`~m3p.planning.paths.GridPlanner`).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit

NO_PREDECESSOR = -9999  # scipy.sparse.csgraph's value


@njit
def _push(hd, hc, n, d, c):
    """Push (d, c) on the binary heap hd/hc of n entries (grown by the caller)."""
    k = n
    while k > 0:
        p = (k - 1) >> 1
        if hd[p] <= d:
            break
        hd[k], hc[k] = hd[p], hc[p]
        k = p
    hd[k], hc[k] = d, c


@njit
def _pop(hd, hc, n):
    """Remove the heap's least entry (n entries before); returns it."""
    d0, c0 = hd[0], hc[0]
    n -= 1
    d, c = hd[n], hc[n]
    k = 0
    while True:
        a = 2 * k + 1
        if a >= n:
            break
        if a + 1 < n and hd[a + 1] < hd[a]:
            a += 1
        if hd[a] >= d:
            break
        hd[k], hc[k] = hd[a], hc[a]
        k = a
    if n > 0:
        hd[k], hc[k] = d, c
    return d0, c0


@njit
def _to_goals(ix, iy, gx, gy, res):
    """The octile distance from cell (ix, iy) to the nearest goal cell, shrunk by a part in
    10^9 so that rounding never makes it exceed a path's length (it stays admissible)."""
    h = np.inf
    for k in range(gx.shape[0]):
        a, b = abs(ix - gx[k]), abs(iy - gy[k])
        h = min(h, res * (max(a, b) + (math.sqrt(2.0) - 1.0) * min(a, b)))
    return h * (1.0 - 1e-9)


@njit(nogil=True)
def goal_search(mask, res, src, goals, zone, zone_cost):
    """(dist (N,), pred (N,)) from cell ``src`` over the free cells of ``mask`` (nx, ny), cell
    index ix * ny + iy, the 8 neighbours at res and res * sqrt(2): A* towards the nearest of
    ``goals`` (the octile distance, consistent on this grid), stopping when every reachable
    goal is settled. Settled cells get their shortest distance and a predecessor on a shortest
    path; the others read inf and NO_PREDECESSOR. Where ``zone`` (nx, ny) is given (an empty
    array: none), a step into a zone cell costs ``zone_cost`` (>= 1) times its length, and
    distances are these costs (the heuristic stays admissible)."""
    nx, ny = mask.shape
    N = nx * ny
    flat = mask.ravel()
    zflat = zone.ravel()
    has_zone = zflat.shape[0] == N
    dist = np.full(N, np.inf)
    pred = np.full(N, NO_PREDECESSOR, dtype=np.int32)
    done = np.zeros(N, dtype=np.bool_)
    want = np.zeros(N, dtype=np.bool_)
    left = 0
    for g in goals:
        if flat[g] and not want[g]:
            want[g] = True
            left += 1
    gx, gy = goals // ny, goals % ny
    r2 = res * math.sqrt(2.0)
    step = (r2, res, r2, res, res, r2, res, r2)
    ddx = (-1, -1, -1, 0, 0, 1, 1, 1)
    ddy = (-1, 0, 1, -1, 1, -1, 0, 1)
    cap = 1024
    hd = np.empty(cap)
    hc = np.empty(cap, dtype=np.int64)
    tch = np.empty(cap, dtype=np.int64)  # the cells given a distance
    dist[src] = 0.0
    hd[0], hc[0], n = 0.0, src, 1
    tch[0], n_t = src, 1
    while n > 0 and left > 0:
        _, c = _pop(hd, hc, n)
        n -= 1
        if done[c]:
            continue  # a stale entry: c was settled at a shorter distance
        done[c] = True
        if want[c]:
            left -= 1
        ix, iy = c // ny, c % ny
        d = dist[c]
        for k in range(8):
            jx, jy = ix + ddx[k], iy + ddy[k]
            if jx < 0 or jy < 0 or jx >= nx or jy >= ny:
                continue
            e = jx * ny + jy
            if done[e] or not flat[e]:
                continue
            nd = d + (step[k] * zone_cost if has_zone and zflat[e] else step[k])
            if nd < dist[e]:
                if n == cap or n_t == cap:
                    cap *= 2
                    hd, hc, tch = _grown(hd, n, cap), _grown(hc, n, cap), _grown(tch, n_t, cap)
                if dist[e] == np.inf:
                    tch[n_t] = e
                    n_t += 1
                dist[e], pred[e] = nd, c
                _push(hd, hc, n, nd + _to_goals(jx, jy, gx, gy, res), e)
                n += 1
    for k in range(n_t):  # reached but not settled: not final, read as not reached
        c = tch[k]
        if not done[c]:
            dist[c], pred[c] = np.inf, NO_PREDECESSOR
    return dist, pred


@njit
def _grown(a, n, cap):
    b = np.empty(cap, dtype=a.dtype)
    b[:n] = a[:n]
    return b
