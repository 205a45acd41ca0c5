"""Compiled kernels (numba) and the numpy paths they replace give the same answers, bit for bit,
so that the compiled path changes the speed of an episode and nothing else, on any CPU (the numpy
paths take exp, log, log1p and arctan2 from m3p.libm, the C library's, as the kernels do; numpy's
own differ in the last bit on CPUs with AVX-512); the two exceptions,
the tracker's measurement update (another solver, equal to round-off) and the planner's goal
search (A*, the same distances; where shortest paths tie it may keep another), are tested for
what they keep."""

import dataclasses

import numpy as np
import pytest

from m3p.config import Config
from m3p.models.sensor import LandmarkSensor
from m3p.planning.paths import FreeGrid, GridPlanner, _shortcut
from m3p.world import load_world
from m3p.world.generate import rooms_world, write_map_world

import reference


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    """A map_server map with markers that face one way (occupancy edges, facing, wall tolerance)."""
    d = tmp_path_factory.mktemp("building")
    write_map_world(rooms_world(2, 3, seed=0, wall=0.1), d / "b.yaml", resolution=0.05, thickness=0.1)
    return load_world(d / "b.yaml")


def _worlds(building):
    return [load_world("maze"), load_world("office"), building]


@pytest.mark.parametrize("soft", [False, True])
def test_the_compiled_visibility_is_every_landmark_against_every_occluder(building, soft):
    # poses near landmarks and walls (the polar map's band and the exact test), a few outside
    # the bounds (every landmark tested): the brute force of tests/reference.py, pair for pair,
    # within the reach the polar map is built for (the tracker's range margin, 0.1 m)
    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        rng = np.random.default_rng(3)
        poses = world.sample_free(1500, rng=rng)
        near = world.landmark_xy[rng.integers(0, len(world.landmark_xy), 500)] + rng.normal(0, 0.15, (500, 2))
        poses = np.concatenate([poses, np.column_stack([near, rng.uniform(-np.pi, np.pi, 500)]),
                                poses[:5] + [50.0, 0.0, 0.0]])
        margin = 0.05 + 0.2 * rng.random(len(poses))
        shift = 0.1 * rng.random(len(poses)) if soft else None
        got = sensor._visible(poses, 0.1, margin, shift)
        want = reference.visible(sensor, poses, 0.1, margin, shift)
        assert len(want[0]) > 1000 and (want[3] < 1).any()
        for a, b in zip(got[:2], want[:2]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(got[2], want[2], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got[3], want[3])


def test_the_compiled_shortcut_keeps_the_numpy_vertices():
    world = load_world("maze")
    grid = FreeGrid(world, 0.02, Config().planner.clearance_margin)
    gp = GridPlanner(grid)
    rng = np.random.default_rng(0)
    starts, goals = world.sample_free(12, rng=rng, margin=0.05), world.sample_free(12, rng=rng, margin=0.05)
    n_paths = 0
    for s, g in zip(starts, goals):
        dist, pred, s_used, _ = gp.from_start(s)
        c = gp.cell(g)
        if not grid.is_free(*g[:2]) or not np.isfinite(dist[c]):
            continue
        cells = [c]
        while pred[cells[-1]] >= 0:
            cells.append(int(pred[cells[-1]]))
        xy = np.column_stack([grid.origin[0] + (np.array(cells[::-1]) // grid.ny + 0.5) * grid.res,
                              grid.origin[1] + (np.array(cells[::-1]) % grid.ny + 0.5) * grid.res])
        np.testing.assert_array_equal(_shortcut(grid, xy), reference._shortcut_numpy(grid, xy))
        n_paths += 1
    assert n_paths >= 8


def _searches(building, n_starts=6):
    """(planner, start, free goals within the neighbourhood radius) on each world."""
    for world in _worlds(building):
        cfg = Config().planner
        gp = GridPlanner(FreeGrid(world, cfg.grid_resolution, cfg.clearance_margin))
        rng = np.random.default_rng(1)
        for s in world.sample_free(n_starts, rng=rng, margin=0.05):
            goals = s[None, :] + np.column_stack([rng.uniform(-1.2, 1.2, (8, 2)), np.zeros(8)])
            yield world, gp, s, goals[gp.grid.free_many(goals)]


def test_the_compiled_goal_search_settles_shortest_distances_and_paths(building):
    from m3p.planning.paths import path_length

    settled_share, n_goals = [], 0
    for world, gp, s, goals in _searches(building):
        (dist, pred, s_used, _), full = gp.from_start(s, goals), gp.from_start(s, None)
        settled = np.flatnonzero(np.isfinite(dist))
        settled_share.append(len(settled) / np.isfinite(full[0]).sum())
        np.testing.assert_array_equal(dist[settled], full[0][settled])  # the same sums, to the bit
        # every settled cell's predecessor is a neighbour one edge shorter: a shortest path
        ny, res = gp.grid.ny, gp.grid.res
        inner = settled[pred[settled] >= 0]
        p = pred[inner].astype(np.int64)
        step = np.abs(inner // ny - p // ny) + np.abs(inner % ny - p % ny)
        assert np.all((np.abs(inner // ny - p // ny) <= 1) & (np.abs(inner % ny - p % ny) <= 1))
        edge = np.where(step == 2, res * np.hypot(1, 1), res)
        np.testing.assert_allclose(dist[inner], dist[p] + edge, rtol=0, atol=1e-12)
        assert np.all(np.isfinite(dist[p]))
        for g in goals:  # each reachable goal is settled, and its path is as long as scipy's
            c = gp.cell(g)
            assert np.isfinite(dist[c]) == np.isfinite(full[0][c])
            if np.isfinite(full[0][c]):
                n_goals += 1
                ours, theirs = gp.path((dist, pred, s_used, []), g), gp.path(full, g)
                assert np.allclose(ours[0], theirs[0]) and np.allclose(ours[-1], theirs[-1])
                # a shortcut of a shortest grid path (between cell centres: the start and the
                # goal lie up to half a cell's diagonal off theirs)
                assert path_length(ours) <= dist[c] + res * np.sqrt(2) + 1e-9
    assert n_goals >= 50
    assert np.median(settled_share) < 0.5  # it stops well before the whole free space


def test_the_compiled_clearance_equals_the_numpy_one(building):
    from m3p.geometry import nearest_segment_distance, point_segment_distance

    rng = np.random.default_rng(2)
    for world in _worlds(building):
        b = world.bounds
        pts = np.column_stack([rng.uniform(b[0] - 0.5, b[2] + 0.5, 5000), rng.uniform(b[1] - 0.5, b[3] + 0.5, 5000)])
        segs = np.concatenate([world.colliders, [[1.0, 1.0, 1.0, 1.0]]])  # with a degenerate segment
        np.testing.assert_array_equal(nearest_segment_distance(pts, segs), point_segment_distance(pts, segs).min(axis=1))


def test_the_compiled_inside_test_of_the_obstacles_is_the_even_odd_rule_of_each():
    from m3p.geometry import points_in_polygons, polygon_edges

    rng = np.random.default_rng(4)
    star = [[2.0 + (1.0 if k % 2 else 0.4) * np.cos(k * np.pi / 5), 2.0 + (1.0 if k % 2 else 0.4) * np.sin(k * np.pi / 5)]
            for k in range(10)]  # a concave polygon
    polys = [np.array(star), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
             np.array([[0.5, 0.5], [3.0, 0.8], [1.0, 3.5]])]  # overlapping the others
    pts = rng.uniform(-0.5, 3.5, (4000, 2))
    pts[:50] = np.concatenate(polys)[rng.integers(0, 17, 50)]  # vertices: the rule's edge cases
    edges = np.concatenate([polygon_edges(p) for p in polys])
    starts = np.cumsum([0] + [len(p) for p in polys])
    want = np.any([reference.points_in_polygon(pts, p) for p in polys], axis=0)
    np.testing.assert_array_equal(points_in_polygons(pts, edges, starts), want)
    assert 500 < want.sum() < 3500
    assert not points_in_polygons(pts, np.zeros((0, 4)), [0]).any()


def test_the_compiled_merge_moments_equal_the_numpy_ones():
    from m3p.belief.mixture import _group_moments

    rng = np.random.default_rng(4)
    M, G = 5000, 700
    means = np.column_stack([rng.uniform(0, 5, M), rng.uniform(0, 5, M), rng.uniform(-np.pi, np.pi, M)])
    A = rng.normal(0, 0.05, (M, 3, 3))
    covs = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(3)
    inv = np.sort(rng.integers(0, G, M))
    rng.shuffle(inv)
    groups = np.array([np.flatnonzero(inv == g)[0] for g in range(G)])
    lw = rng.normal(0, 1, M)
    wn = np.exp(lw - np.array([np.logaddexp.reduce(lw[inv == g]) for g in range(G)])[inv])
    beta = rng.uniform(0, 2, M)
    for a, b in zip(_group_moments(means, covs, beta, groups, inv, wn),
                    reference.group_moments(means, covs, beta, groups, inv, wn)):
        np.testing.assert_array_equal(a, b)


def test_the_sequential_greedy_merge_equals_the_rounds():
    from m3p.belief.mixture import _greedy_owner

    rng = np.random.default_rng(5)
    for M, E in ((50, 200), (2000, 12000), (3000, 3000)):
        i, j = rng.integers(0, M, E), rng.integers(0, M, E)
        pairs = np.unique(np.sort(np.column_stack([i, j])[i != j], axis=1), axis=0)
        order = rng.permutation(M)
        rank = np.empty(M, dtype=np.int64)
        rank[order] = np.arange(M)
        a, b = pairs[:, 0], pairs[:, 1]
        heavy, light = np.where(rank[a] < rank[b], a, b), np.where(rank[a] < rank[b], b, a)
        np.testing.assert_array_equal(_greedy_owner(M, heavy, light, order, rank),
                                      reference.greedy_owner_rounds(M, heavy, light, order, rank))


def test_the_visible_pairs_without_observations_are_those_of_visible(building):
    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        poses = world.sample_free(2000, rng=np.random.default_rng(6))
        n, l, _ = sensor.visible(poses)
        a, b = sensor.visible_pairs(poses)
        np.testing.assert_array_equal(a, n)
        np.testing.assert_array_equal(b, l)


def test_the_tiled_clearance_grid_equals_every_point_against_every_wall(building):
    for world in _worlds(building) + [load_world("four-rooms")]:
        b, res = world.bounds, 0.03
        xs = b[0] + (np.arange(int(np.ceil((b[2] - b[0]) / res))) + 0.5) * res
        ys = b[1] + (np.arange(int(np.ceil((b[3] - b[1]) / res))) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        tiled = world._clearance_tiles(gx, gy, res, tile=17)
        np.testing.assert_array_equal(tiled, world.clearance(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape))


def test_the_grid_graph_is_the_canonical_matrix_of_its_edges():
    import scipy.sparse as sp

    from m3p.planning.paths import grid_graph

    free = np.random.default_rng(7).random((37, 23)) < 0.7
    nx, ny = free.shape
    rows, cols, wts = [], [], []
    for ix in range(nx):  # every edge, one by one
        for iy in range(ny):
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    jx, jy = ix + dx, iy + dy
                    if (dx or dy) and 0 <= jx < nx and 0 <= jy < ny and free[ix, iy] and free[jx, jy]:
                        rows.append(ix * ny + iy)
                        cols.append(jx * ny + jy)
                        wts.append(0.02 * np.hypot(dx, dy))
    ref = sp.csr_matrix((wts, (rows, cols)), shape=(nx * ny, nx * ny))
    g = grid_graph(free, 0.02)
    for a, b in ((g.indptr, ref.indptr), (g.indices, ref.indices), (g.data, ref.data)):
        np.testing.assert_array_equal(a, b)


def _clustered_modes(seed, M=6000, heading_std=0.05):
    rng = np.random.default_rng(seed)
    centres = np.column_stack([rng.uniform(0, 20, 300), rng.uniform(0, 3, 300), rng.uniform(-np.pi, np.pi, 300)])
    means = centres[rng.integers(0, 300, M)] + rng.normal(0, [0.03, 0.03, heading_std], (M, 3))
    means[:, 2] = (means[:, 2] + np.pi) % (2 * np.pi) - np.pi
    covs = np.broadcast_to(np.diag([0.03 ** 2, 0.03 ** 2, heading_std ** 2]), (M, 3, 3)).copy()
    covs[::7] *= 2.0  # not all alike
    return means, covs, rng.normal(0, 1, M), rng.uniform(0, 1, M)


@pytest.mark.parametrize("heading_std", [0.05, 0.6, 1.2, 3.0])
def test_the_compiled_grid_finds_the_close_pairs_of_the_kd_tree(heading_std):
    # heading boxes from a 20th of a turn (periodic) through a few cells to beyond a half turn
    # (heading not searched); a dense prior's regular grid, with its seam at -pi
    from m3p.belief.close_pairs import close_pairs

    grid = np.stack(np.meshgrid(np.arange(0, 1, 0.05), np.arange(0, 1, 0.05),
                                np.linspace(-np.pi, np.pi, 30, endpoint=False), indexing="ij"), -1).reshape(-1, 3)
    gcovs = np.broadcast_to(np.diag([0.04 ** 2, 0.04 ** 2, heading_std ** 2]), (len(grid), 3, 3)).copy()
    for means, covs in (_clustered_modes(9, heading_std=heading_std)[:2], (grid, gcovs)):
        found = [np.column_stack(close_pairs(means, covs, 1.0)), np.column_stack(reference.tree_search(means, covs, 1.0))]
        pairs = [set(map(tuple, f)) for f in found]
        assert len(pairs[0]) > 1000 and pairs[0] == pairs[1]
        assert len(found[0]) == len(pairs[0]) and (found[0][:, 0] < found[0][:, 1]).all()  # each pair once, i < j


def test_the_compiled_measurement_update_equals_the_reference_to_round_off():
    # Cholesky, mode by mode, against LAPACK on padded stacks (tests/reference.py): equal to
    # round-off. Modes with 1 to 12 matched pairs, 1 and 3 relinearisations
    from m3p.belief.ekf_kernel import _iekf

    world = load_world("maze")
    sensor = LandmarkSensor(world)
    rng = np.random.default_rng(11)
    N, n_pairs = 400, rng.integers(1, 13, 300)
    modes = rng.choice(N, 300, replace=False)
    f = np.repeat(modes, n_pairs)
    rng.shuffle(f)
    l = rng.integers(0, len(world.landmark_xy), len(f))
    fm = world.sample_free(N, rng=rng)
    A = rng.normal(0, 0.05, (N, 3, 3))
    fP = A @ np.swapaxes(A, 1, 2) + np.diag([1e-4, 1e-4, 1e-3])
    z = sensor.h(fm[f] + rng.normal(0, [0.05, 0.05, 0.05], (len(f), 3)), sensor.lm_xy[l])
    R = sensor.R(z[:, 0])
    for iterations in (1, 3):
        want = reference.ekf_update(sensor, fm, fP, f, l, R, z, iterations)
        order = np.argsort(f, kind="stable")
        groups, start = np.unique(f[order], return_index=True)
        got = fm.copy(), fP.copy()
        _iekf(got[0], got[1], groups, np.append(start, len(order)), sensor.lm_xy[l[order]], z[order],
              np.ascontiguousarray(R[order][:, [0, 1], [0, 1]]), iterations)
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-8, atol=1e-14)
        untouched = np.setdiff1d(np.arange(N), modes)
        np.testing.assert_array_equal(got[0][untouched], fm[untouched])
        assert not np.allclose(got[0][modes], fm[modes])  # the update did something


def test_the_compiled_counting_tally_and_shared_views_give_the_numpy_estimate(monkeypatch):
    import m3p.planning.counting as counting
    from m3p.agent import make_context
    from m3p.belief import GaussianMixtureBelief
    from m3p.planning.counting import estimate_candidates
    from m3p.planning.m3p import M3PPlanner
    from m3p.planning.policy import PathSet
    from m3p.world.loader import world_from_dict

    d = rooms_world(3, 4, seed=0)
    world = world_from_dict(d, source="rooms-3x4")
    cfg = Config()
    ctx = make_context(world, dataclasses.replace(cfg, planner=cfg.planner.with_(exact_rollout_limit=0)))
    p = np.array(d["start_pose"], dtype=float)
    rng = np.random.default_rng(4)
    means = np.array([[p[0] + k * 1.2, p[1] + r * 1.9, p[2]] for r in range(3) for k in range(4)])
    means += np.column_stack([rng.normal(0, 0.05, (len(means), 2)), rng.normal(0, 0.1, len(means))])
    b = GaussianMixtureBelief.uniform(means, np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2]))
    c = M3PPlanner(ctx).plan(b, rng=np.random.default_rng(0)).candidates
    paths = PathSet.from_paths([k.path for k in c], [k.target[2] for k in c])

    def estimate(share, kernels):
        with monkeypatch.context() as m:
            if not kernels:  # the bookkeeping of tests/reference.py
                m.setattr(counting, "_needed_kernel", reference._needed)
                m.setattr(counting, "_tally_kernel", reference._tally)
            return estimate_candidates(b, np.array([k.mode for k in c]), paths, ctx.controller, ctx.tracker,
                                       ctx.sensor, world, horizon_steps=ctx.horizon_steps, c_fail=1.0,
                                       time_weight=1e-3, share=share)

    out = [estimate(False, False), estimate(False, True), estimate(True, True)]
    assert len(c) >= 12 and out[0].removed.sum() > 0 and (out[0].removed < len(b) - 1).any()
    for other in out[1:]:
        for name in ("score", "gain", "collision_prob", "expected_time", "removed", "final_entropy"):
            np.testing.assert_array_equal(getattr(out[0], name), getattr(other, name), err_msg=name)


def test_the_visibility_split_over_threads_gives_one_calls_pairs_to_the_bit(building, monkeypatch):
    import m3p.jit as jit

    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        rng = np.random.default_rng(8)
        poses = world.sample_free(5000, rng=rng)
        shift = rng.uniform(0.0, 0.12, len(poses))  # some beyond the visible set's shift: every landmark
        bm = rng.uniform(0.0, 0.3, len(poses))
        monkeypatch.setattr(jit, "THREAD_BLOCK", 10**9)
        one = sensor.visible_soft(poses, 0.1, bm, shift)
        monkeypatch.setattr(jit, "THREAD_BLOCK", 700)
        monkeypatch.setattr(jit, "threads", lambda: 3)
        split = sensor.visible_soft(poses, 0.1, bm, shift)
        assert len(one[0]) > 1000
        for a, b in zip(one, split):
            np.testing.assert_array_equal(a, b)


def test_the_kernels_threads_follow_set_threads_then_m3p_threads_then_the_cores(monkeypatch):
    import m3p.jit as jit

    monkeypatch.setattr(jit, "_threads", None)
    monkeypatch.setenv("M3P_THREADS", "3")
    assert jit.threads() == 3
    monkeypatch.delenv("M3P_THREADS")
    assert jit.threads() == 3  # read once
    jit._threads = None
    assert jit.threads() == max(1, min(8, jit.cores()))
    jit.set_threads(1)  # a bench worker's share on a 2-core machine with 2 workers
    assert jit.threads() == 1
    blocks = []
    jit.blocks_in_threads(lambda a, b: blocks.append((a, b)), 100_000)
    assert blocks == [(0, 100_000)]  # one block, in the calling thread


def _mixtures(world, rng, B=6, M=40):
    """B mixtures of M modes scattered about B true poses (some near the truth, some near the
    edges of what it sees) and the true sensor's scans."""
    truth = world.sample_free(B, rng=rng)
    means = truth[:, None, :] + rng.normal(0, [0.15, 0.15, 0.2], (B, M, 3))
    A = rng.normal(0, 0.04, (B, M, 3, 3))
    covs = A @ np.swapaxes(A, -1, -2) + np.diag([1e-4, 1e-4, 1e-3])
    return truth, means, covs


@pytest.mark.parametrize("weight_model", ["detection", "paper"])
def test_the_tracker_step_equals_the_numpy_reference_to_round_off(building, weight_model):
    # the compiled scan step against tests/reference.py over three scans (the accounts of one
    # scan's detections carried into the next), dead modes, weights, divergence times, false
    # detections, both finishes and tempers, and a scan with two detections of one id in one
    # view (the optimal assignment): the same pairs, matches, survivors and counts; states to
    # round-off
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    for world in _worlds(building):
        rng = np.random.default_rng(7)
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world),
                                    TrackerConfig(weight_model=weight_model))
        truth, means, covs = _mixtures(world, rng, B=8, M=30)
        B, M = means.shape[:2]
        alive = rng.random((B, M)) < 0.8
        log_w = np.where(alive, rng.normal(0.0, 1.0, (B, M)), -np.inf)
        beta = np.where(rng.random((B, M)) < 0.5, rng.uniform(0.0, 2.0, (B, M)), 0.0)
        u = rng.uniform([0.0, -0.5], [0.4, 0.5], (B, 2))
        misses, matched, missed = None, 0, 0
        for scan in range(3):
            ids, z = _scan_batch(tr, truth, rng)
            if scan == 2:  # a repeated detection: two of one id in one mixture's view
                b, d = np.argwhere(ids >= 0)[0]
                extra = np.full((B, 1), -1)
                extra[b] = ids[b, d]
                ids, z = np.concatenate([ids, extra], 1), np.concatenate([z, z[:, d:d + 1] + [0.01, 0.005]], 1)
            for finish, temper in ((True, None), (False, 0.7)):
                args = (means, covs, log_w, beta, alive, u, ids, z)
                kw = dict(misses=misses, finish=finish, temper=temper)
                got, want = tr.step_batch(*args, **kw), reference.scan_step(tr, *args, **kw)
                _assert_close_step(got, want)
            means, covs, log_w, beta, alive, aux = got
            misses = aux["misses"] if weight_model == "detection" else None
            matched += aux["n_match"].sum()
            missed += (aux["n_pred"] > aux["n_match"]).sum()
        assert matched > 20 and missed > 20  # hits and misses


def _assert_close_step(a, b):
    np.testing.assert_array_equal(a[4], b[4])  # the same survivors
    alive = b[4]
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-7, atol=1e-13)
    np.testing.assert_allclose(a[2][alive], b[2][alive], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(np.isfinite(a[2]), np.isfinite(b[2]))
    np.testing.assert_allclose(a[3], b[3], rtol=1e-12)
    for key in ("n_pred", "n_match", "inconsistent"):
        np.testing.assert_array_equal(a[5][key], b[5][key])
    np.testing.assert_allclose(a[5]["unexplained"], b[5]["unexplained"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a[5]["max_loglik"], b[5]["max_loglik"], rtol=1e-9, atol=1e-9)
    if b[5]["misses"] is not None:
        np.testing.assert_array_equal(a[5]["misses"].keys, b[5]["misses"].keys)
        np.testing.assert_allclose(a[5]["misses"].pd, b[5]["misses"].pd, rtol=1e-9, atol=1e-300)


def test_the_compiled_assignment_is_scipys_optimum():
    # modes whose pairs compete for detections (one id in view twice, or detected twice): the
    # compiled Hungarian against scipy's linear_sum_assignment, rectangular both ways
    from m3p.belief.step_kernel import _assign

    rng = np.random.default_rng(4)
    for trial in range(300):
        sizes = rng.integers(1, 6, rng.integers(1, 5))
        pf = np.repeat(np.arange(len(sizes)), sizes)
        D = int(rng.integers(1, 7))
        gated = rng.random((len(pf), D)) < 0.5
        d2 = rng.uniform(0.0, 9.0, (len(pf), D))
        k, d = _assign(pf, gated, d2)
        rk, rd = reference.assign(pf, gated, d2)
        got, want = sorted(zip(k.tolist(), d.tolist())), sorted(zip(rk.tolist(), rd.tolist()))
        assert got == want, (trial, got, want)
        assert np.all(np.diff(pf[k]) >= 0)  # mode by mode, as the measurement update reads them


@pytest.mark.parametrize("x", [np.linspace(-45, 45, 9001), np.array([-1e3, -38.6, -20.0, -19.99, 6.0, 8.3, 38.6, 1e6])])
def test_the_compiled_normal_tails_are_scipys_to_round_off(x):
    from scipy.special import log_ndtr, ndtr

    from m3p.belief.margins_kernel import _log_ndtr, _ndtr

    np.testing.assert_allclose([_ndtr(v) for v in x], ndtr(x), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose([_log_ndtr(v) for v in x], log_ndtr(x), rtol=1e-12, atol=1e-300)


def test_the_tracker_step_split_over_threads_gives_one_calls_step_to_the_bit(building, monkeypatch):
    # the step's blocks of modes on threads, each mode's step its own
    import m3p.jit as jit
    from m3p.belief import step_kernel
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    blocks = []
    real_blocks = step_kernel.blocks_in_threads
    monkeypatch.setattr(step_kernel, "blocks_in_threads", lambda *a: blocks.append(real_blocks(*a)) or blocks[-1])
    for world in _worlds(building):
        rng = np.random.default_rng(9)
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world), TrackerConfig())
        truth, means, covs = _mixtures(world, rng, B=20)
        B, M = means.shape[:2]
        ids, z = _scan_batch(tr, truth, rng, false_positive_rate=0.0)
        args = (means, covs, np.full((B, M), -np.log(M)), np.zeros((B, M)), np.ones((B, M), dtype=bool),
                rng.uniform([0.0, -0.5], [0.4, 0.5], (B, 2)), ids, z)
        monkeypatch.setattr(jit, "THREAD_BLOCK", 10**9)
        one = tr.step_batch(*args)
        monkeypatch.setattr(jit, "THREAD_BLOCK", 100)
        monkeypatch.setattr(jit, "threads", lambda: 3)
        split = tr.step_batch(*args)
        assert one[5]["n_pred"].sum() > 300  # enough pairs for three blocks
        _assert_same_step(one, split)
    # the step ran once in one block and once in three per world
    assert [len(b) for b in blocks] == [1, 3] * len(_worlds(building))


def _scan_batch(tr, truth, rng, false_positive_rate=0.3):
    """The true sensor's scans of each truth as step_batch's padded (ids (B, D), z (B, D, 2))."""
    scans = [tr.sensor.sample(t, rng=rng, false_positive_rate=false_positive_rate) for t in truth]
    D = max(1, max(len(s.ids) for s in scans))
    ids, z = np.full((len(truth), D), -1), np.zeros((len(truth), D, 2))
    for b, s in enumerate(scans):
        ids[b, :len(s.ids)], z[b, :len(s.ids)] = s.ids, s.z
    return ids, z


def _assert_same_step(a, b):
    for x, y in zip(a[:5], b[:5]):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    for key in ("n_pred", "n_match", "inconsistent", "max_loglik", "unexplained"):
        assert a[5][key].dtype == b[5][key].dtype, key
        np.testing.assert_array_equal(a[5][key], b[5][key])
    for f in ("keys", "pd"):
        np.testing.assert_array_equal(getattr(a[5]["misses"], f), getattr(b[5]["misses"], f))


def _drive_both(world, rng, n_paths=12, steps=400):
    """Paths of the planner's grid search from free starts, followed by both controllers from
    perturbed starts with the motion model, step by step; yields each step's two outputs."""
    from m3p.models.motion import UnicycleModel
    from m3p.planning.policy import Controller, PathSet

    cfg = Config().planner
    gp = GridPlanner(FreeGrid(world, cfg.grid_resolution, cfg.clearance_margin))
    pts = world.sample_free(8 * n_paths, rng=rng)
    pts = pts[gp.grid.free_many(pts)]
    starts, ends = pts[:n_paths], pts[n_paths:2 * n_paths]
    paths = []
    for s, g in zip(starts, ends):
        search = gp.from_start(s)
        paths.append(gp.path(search, g) if np.isfinite(search[0][gp.cell(g)]) else None)
    keep = [k for k, p in enumerate(paths) if p is not None]
    assert len(keep) >= n_paths // 2
    ps = PathSet.from_paths([paths[k] for k in keep], ends[keep, 2])
    rows = np.repeat(np.arange(len(keep)), 3)  # three estimates per path, as rollouts share paths
    x = np.column_stack([ps.pts[rows, 0] + rng.normal(0.0, 0.05, (len(rows), 2)),
                         rng.uniform(-np.pi, np.pi, len(rows))])
    compiled = Controller(world.motion, cfg.lookahead, cfg.heading_gain)
    motion = UnicycleModel(world.motion)
    prog = np.zeros(len(rows))
    for _ in range(steps):
        a = compiled.control(x, ps, prog, rows=rows)
        b = reference.control(compiled, x, ps, prog, rows=rows)
        yield a, b
        x, prog = motion.f(x, b[0]), b[1]


def test_libm_gives_the_c_librarys_functions_to_the_bit():
    # m3p.libm against the scalar functions the kernels call, on arguments where numpy's SIMD
    # versions differ from them (a few in a hundred on CPUs with AVX-512), the edges of their
    # domains and numpy's shapes; errors are numpy's warnings, as numpy's own functions give
    import math
    import warnings

    from m3p import libm

    rng = np.random.default_rng(3)
    x, y = rng.uniform(-30.0, 30.0, 5000), rng.normal(0.0, 1.0, 5000)
    p = np.concatenate([rng.uniform(0.0, 1.0, 5000), [0.0, 1e-300, 1.0, np.inf]])
    cases = [(libm.exp, math.exp, (x,)), (libm.log, math.log, (p,)), (libm.log1p, math.log1p, (-p[:-1],)),
             (libm.arctan2, math.atan2, (y, x))]
    for ours, theirs, args in cases:
        with np.errstate(divide="ignore"):
            got = ours(*args)
        want = np.array([_c_value(theirs, *a) for a in zip(*args)])
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes(), ours.__name__
    assert libm.arctan2(np.ones((2, 3)), np.ones(3)).shape == (2, 3) and libm.log(np.zeros((0, 4))).shape == (0, 4)
    with np.errstate(invalid="ignore"):
        assert np.isnan(libm.log(np.array([-1.0]))).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RuntimeWarning, match="divide by zero"):
            libm.log(np.array([0.0]))


def _c_value(fn, *a):
    """fn(*a), with the C library's answer where Python's math raises (log(0) is -inf)."""
    try:
        return fn(*a)
    except (ValueError, OverflowError):
        return -np.inf if a[0] == 0.0 or a[0] == -1.0 else np.inf


def test_the_compiled_controller_gives_the_numpy_controls_to_the_bit(building):
    arrived = 0
    for world in _worlds(building):
        for (ua, pa, da), (ub, pb, db) in _drive_both(world, np.random.default_rng(5)):
            assert ua.tobytes() == ub.tobytes() and pa.tobytes() == pb.tobytes()  # signed zeros too
            np.testing.assert_array_equal(da, db)
        arrived += int(db.sum())
    assert arrived >= 40  # the runs reached their targets' headings: the final turn was compared too


def test_the_compiled_controller_equals_the_numpy_one_off_the_path_and_at_any_progress():
    """Random polylines (short and long segments, repeated end points from the padding),
    estimates on, near and far from them, any progress: the rows the rollouts cannot reach."""
    from m3p.planning.policy import Controller, PathSet

    world, rng = load_world("maze"), np.random.default_rng(11)
    compiled = Controller(world.motion, 0.3, 1.5)
    for trial in range(150):
        C = int(rng.integers(1, 12))
        paths = [np.cumsum(rng.normal(size=(int(rng.integers(2, 25)), 2)) * rng.choice([0.01, 0.1, 0.5]), axis=0)
                 for _ in range(C)]
        ps = PathSet.from_paths(paths, rng.uniform(-np.pi, np.pi, C))
        B = int(rng.integers(1, 100))
        rows = rng.integers(0, C, B)
        near = ps.pts[rows, -1] if trial % 3 == 0 else ps.pts[rows, rng.integers(0, ps.pts.shape[1], B)]
        est = np.column_stack([near + rng.normal(size=(B, 2)) * rng.choice([0.0, 0.01, 0.3]),
                               rng.uniform(-np.pi, np.pi, B)])
        prog = rng.uniform(0.0, 1.0, B) * ps.total[rows] * rng.choice([0.0, 1.0])
        (ua, pa, da), (ub, pb, db) = (compiled.control(est, ps, prog, rows=rows),
                                      reference.control(compiled, est, ps, prog, rows=rows))
        assert ua.tobytes() == ub.tobytes() and pa.tobytes() == pb.tobytes(), trial
        np.testing.assert_array_equal(da, db)


def test_the_compiled_occupancy_distance_is_the_distance_to_the_nearest_occupied_cell(building):
    """OccupancyGrid.signed_distance against the distance to every occupied cell (a square), for
    points in free cells, in occupied ones, on cell edges and outside the map, and a map whose
    origin is rotated: equal to round-off but for ties within a fraction of a cell."""
    import m3p.world.occupancy as occupancy

    grid = building.occupancy
    rotated = occupancy.OccupancyGrid(grid.occupied, grid.resolution, (1.0, -2.0, 0.4))
    rng = np.random.default_rng(12)
    for g in (grid, rotated):
        e = g.extent()
        pts = np.column_stack([rng.uniform(e[0] - 0.5, e[2] + 0.5, 3000), rng.uniform(e[1] - 0.5, e[3] + 0.5, 3000)])
        pts[:100] = np.round(pts[:100] / g.resolution) * g.resolution
        a = g.signed_distance(pts)
        b = reference.signed_distance(g, pts)
        assert (a > 0).mean() > 0.3 and (a < 0).any()  # free and not free both met
        np.testing.assert_array_equal(a < 0, b < 0)
        close = np.isclose(a, b, rtol=0, atol=1e-9)
        assert close.mean() > 0.995 and np.all(a[~close] >= b[~close] - 1e-9)
        assert np.all(a[~close] <= b[~close] + 0.5 * g.resolution)


def test_the_compiled_prediction_equals_the_matrix_products():
    """UnicycleModel.predict against f and F P F^T + G Q G^T by matrix products, for any controls
    (zero, -0.0, both signs) and headings (+-pi): the poses to round-off (headings as angles)."""
    from m3p.models import UnicycleModel

    m = UnicycleModel(load_world("maze").motion)
    rng = np.random.default_rng(21)
    N = 20000
    x = np.column_stack([rng.uniform(-5, 5, N), rng.uniform(-5, 5, N), rng.uniform(-4, 4, N)])
    A = rng.normal(0, 0.1, (N, 3, 3))
    P = A @ A.transpose(0, 2, 1)
    u = np.column_stack([rng.uniform(-0.6, 0.6, N), rng.uniform(-0.8, 0.8, N)])
    u[:500], u[500:1000, 0] = 0.0, -0.0
    x[1000:1100, 2], x[1100:1200, 2] = np.pi, -np.pi
    for dt in (None, 0.37):
        (xa, Pa), (xb, Pb) = m.predict(x, P, u, dt), reference.predict(m, x, P, u, dt)
        np.testing.assert_allclose(xa[:, :2], xb[:, :2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.abs(np.angle(np.exp(1j * (xa[:, 2] - xb[:, 2])))), 0.0, atol=1e-12)
        assert np.all(np.abs(xa[:, 2]) <= np.pi)
        np.testing.assert_allclose(Pa, Pb, rtol=1e-10, atol=1e-15)
        np.testing.assert_array_equal(Pa, Pa.transpose(0, 2, 1))


def test_the_compiled_collision_grid_gives_the_exact_clearances_answers(building):
    """World.in_collision with a clearance grid cached against the exact clearance of every
    point (by walls, in the open, outside the bounds, for two margins)."""
    for world in _worlds(building):
        world.clearance_grid(0.02)
        b = world.bounds
        rng = np.random.default_rng(17)
        pts = np.column_stack([rng.uniform(b[0] - 0.3, b[2] + 0.3, 30000), rng.uniform(b[1] - 0.3, b[3] + 0.3, 30000)])
        for margin in (0.0, 0.05):
            a = world.in_collision(pts, margin)
            c = world.clearance(pts) < world.robot_radius + margin
            assert a.any() and not a.all()
            np.testing.assert_array_equal(a, c)
