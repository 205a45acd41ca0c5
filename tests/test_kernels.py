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
from m3p.jit import available
from m3p.models.sensor import LandmarkSensor
from m3p.planning.paths import FreeGrid, GridPlanner, _shortcut, _shortcut_numpy
from m3p.world import load_world
from m3p.world.generate import rooms_world, write_map_world

pytestmark = pytest.mark.skipif(not available(), reason="numba is not installed")


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    """A map_server map with markers that face one way (occupancy edges, facing, wall tolerance)."""
    d = tmp_path_factory.mktemp("building")
    write_map_world(rooms_world(2, 3, seed=0, wall=0.1), d / "b.yaml", resolution=0.05, thickness=0.1)
    return load_world(d / "b.yaml")


def _worlds(building):
    return [load_world("maze"), load_world("office"), building]


@pytest.mark.parametrize("soft", [False, True])
def test_the_compiled_visibility_equals_the_numpy_one(building, soft):
    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        rng = np.random.default_rng(3)
        poses = world.sample_free(3000, rng=rng)
        # poses near landmarks and walls (the polar map's band), and a few outside the bounds
        near = world.landmark_xy[rng.integers(0, len(world.landmark_xy), 1000)] + rng.normal(0, 0.15, (1000, 2))
        poses = np.concatenate([poses, np.column_stack([near, rng.uniform(-np.pi, np.pi, 1000)]),
                                poses[:5] + [50.0, 0.0, 0.0]])
        margin = 0.05 + 0.2 * rng.random(len(poses))
        shift = 0.1 * rng.random(len(poses)) if soft else None
        out = []
        for kernel in (False, True):
            sensor.use_kernel = kernel
            # two chunk sizes: a chunk with a pose outside the bounds tests every landmark
            out.append(sensor._visible(poses, 0.3, margin, shift, 4096) + sensor._visible(poses, 0.3, margin, shift, 700))
        assert len(out[0][0]) > 1000
        for a, b in zip(*out):
            np.testing.assert_array_equal(a, b)


def test_the_compiled_occlusion_test_equals_the_numpy_one(building):
    # points near landmarks and walls (the polar map's band and the exact test), every landmark
    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        rng = np.random.default_rng(5)
        lm = rng.integers(0, len(world.landmark_xy), 6000)
        pts = np.concatenate([world.sample_free(3000, rng=rng)[:, :2],
                              world.landmark_xy[lm[:3000]] + rng.normal(0, 0.3, (3000, 2))])
        sensor.use_kernel = True
        compiled = sensor.occluded(pts, lm)
        assert 0.05 < compiled.mean() < 0.95
        np.testing.assert_array_equal(compiled, sensor._occluded(pts, lm))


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
        np.testing.assert_array_equal(_shortcut(grid, xy), _shortcut_numpy(grid, xy))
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


def test_scipys_search_bounded_by_its_goals_gives_the_unbounded_paths(building, monkeypatch):
    import m3p.planning.paths as paths

    monkeypatch.setattr(paths, "jit_available", lambda: False)  # the path taken without numba
    cut_short = {}
    for world, gp, s, goals in _searches(building):
        bounded, full = gp.from_start(s, goals), gp.from_start(s)
        reached = np.isfinite(bounded[0])
        cut_short[world.source] = cut_short.get(world.source, 0) + int(reached.sum() < np.isfinite(full[0]).sum())
        np.testing.assert_array_equal(bounded[0][reached], full[0][reached])
        np.testing.assert_array_equal(bounded[1][reached], full[1][reached])
        for g in goals:
            if np.isfinite(full[0][gp.cell(g)]):
                np.testing.assert_array_equal(gp.path(bounded, g), gp.path(full, g))
    assert min(cut_short.values()) >= 3, cut_short  # the bound does stop the search early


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


def test_the_compiled_merge_moments_equal_the_numpy_ones():
    from m3p.belief.mixture import _group_moments, _group_moments_numpy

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
                    _group_moments_numpy(means, covs, beta, groups, inv, wn)):
        np.testing.assert_array_equal(a, b)


def test_the_sequential_greedy_merge_equals_the_rounds():
    from m3p.belief.mixture import _greedy_owner, _greedy_owner_rounds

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
                                      _greedy_owner_rounds(M, heavy, light, order, rank))


def test_the_visible_pairs_without_observations_are_those_of_visible(building):
    for world in _worlds(building):
        sensor = LandmarkSensor(world)
        poses = world.sample_free(2000, rng=np.random.default_rng(6))
        n, l, _ = sensor.visible(poses)
        for kernel in (True, False):
            sensor.use_kernel = kernel
            a, b = sensor.visible_pairs(poses)
            np.testing.assert_array_equal(a, n)
            np.testing.assert_array_equal(b, l)


def test_the_tiled_clearance_grid_equals_every_point_against_every_wall(building):
    for world in _worlds(building) + [load_world("four-rooms")]:
        b, res = world.bounds, 0.03
        xs, ys = b[0] + (np.arange(int(np.ceil((b[2] - b[0]) / res))) + 0.5) * res, b[1] + (np.arange(int(np.ceil((b[3] - b[1]) / res))) + 0.5) * res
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


def test_merging_in_slabs_gives_the_merges_of_one_search(monkeypatch):
    import m3p.belief.close_pairs as cp
    import m3p.belief.mixture as mixture

    means, covs, lw, beta = _clustered_modes(8)  # clustered, so that many pairs merge, over many slabs
    monkeypatch.setattr(cp, "jit_available", lambda: False)  # the KD-tree search
    monkeypatch.setattr(cp, "SLAB_POINTS", 10 ** 9)
    one = mixture.merge_modes(means, covs, lw, beta, 1.0)
    monkeypatch.setattr(cp, "SLAB_POINTS", 250)
    slabs = mixture.merge_modes(means, covs, lw, beta, 1.0)
    assert one[5] > 1000  # many merges
    for a, b in zip(one, slabs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("heading_std", [0.05, 0.6, 1.2, 3.0])
def test_the_compiled_grid_finds_the_close_pairs_of_the_kd_tree(heading_std):
    # heading boxes from a 20th of a turn (periodic) through a few cells to beyond a half turn
    # (heading not searched); a dense prior's regular grid, with its seam at -pi
    from m3p.belief.close_pairs import close_pairs

    grid = np.stack(np.meshgrid(np.arange(0, 1, 0.05), np.arange(0, 1, 0.05),
                                np.linspace(-np.pi, np.pi, 30, endpoint=False), indexing="ij"), -1).reshape(-1, 3)
    gcovs = np.broadcast_to(np.diag([0.04 ** 2, 0.04 ** 2, heading_std ** 2]), (len(grid), 3, 3)).copy()
    for means, covs in (_clustered_modes(9, heading_std=heading_std)[:2], (grid, gcovs)):
        found = [np.column_stack(close_pairs(means, covs, 1.0, compiled=c)) for c in (True, False)]
        pairs = [set(map(tuple, f)) for f in found]
        assert len(pairs[0]) > 1000 and pairs[0] == pairs[1]
        assert len(found[0]) == len(pairs[0]) and (found[0][:, 0] < found[0][:, 1]).all()  # each pair once, i < j


def test_the_compiled_measurement_update_equals_the_numpy_one_to_round_off():
    # a different solver (Cholesky, mode by mode, against LAPACK on padded stacks): equal to
    # round-off, not bit for bit. Modes with 1 to 12 matched pairs, 1 and 3 relinearisations
    from m3p.belief import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    world = load_world("maze")
    rng = np.random.default_rng(11)
    N, n_pairs = 400, rng.integers(1, 13, 300)
    modes = rng.choice(N, 300, replace=False)
    f = np.repeat(modes, n_pairs)
    rng.shuffle(f)
    l = rng.integers(0, len(world.landmark_xy), len(f))
    fm = world.sample_free(N, rng=rng)
    A = rng.normal(0, 0.05, (N, 3, 3))
    fP = A @ np.swapaxes(A, 1, 2) + np.diag([1e-4, 1e-4, 1e-3])
    for iterations in (1, 3):
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world),
                                    TrackerConfig(iekf_iterations=iterations))
        z = tr.sensor.h(fm[f] + rng.normal(0, [0.05, 0.05, 0.05], (len(f), 3)), tr.sensor.lm_xy[l])
        R = tr.sensor.R(z[:, 0])
        out = []
        for kernel in (True, False):
            tr.use_kernel = kernel
            out.append(tr._ekf_update(fm.copy(), fP.copy(), f, l, R, z))
        np.testing.assert_allclose(out[0][0], out[1][0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-8, atol=1e-14)
        untouched = np.setdiff1d(np.arange(N), modes)
        np.testing.assert_array_equal(out[0][0][untouched], fm[untouched])
        assert not np.allclose(out[0][0][modes], fm[modes])  # the update did something


def test_the_compiled_counting_tally_and_shared_views_give_the_numpy_estimate():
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
    out = [estimate_candidates(b, np.array([k.mode for k in c]), paths, ctx.controller, ctx.tracker, ctx.sensor,
                               world, horizon_steps=ctx.horizon_steps, c_fail=1.0, time_weight=1e-3,
                               use_kernel=kernel, share=share) for kernel, share in ((False, False), (True, False), (True, True))]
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


def test_the_compiled_pose_margins_and_conditioning_equal_the_numpy_ones(building):
    from m3p.belief import visibility as vis
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    for world in _worlds(building):
        rng = np.random.default_rng(5)
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world), TrackerConfig())
        _, means, covs = _mixtures(world, rng, B=20)
        fm, fP = means.reshape(-1, 3), covs.reshape(-1, 3, 3)
        shift = np.clip(2 * np.sqrt(np.maximum(fP[:, 0, 0], fP[:, 1, 1])), 0.02, 0.1)
        pi, pl, zhat, clear = tr.sensor.visible_soft(fm, 0.2, 0.2, shift)
        missed = rng.random(len(pi)) < 0.7
        out = {}
        for kernel in (False, True):
            tr.use_kernel = kernel
            H, Rm, Sx = tr._pair_gaussians(fm, fP, pi, pl, zhat)
            mg = vis.pose_margins(tr.sensor, fm, fP, pi, pl, zhat, H, Sx, clear, shift[pi], 0.9, 0.05, 0.03,
                                  kernel=kernel)
            log_miss = np.log1p(-np.minimum(mg.pd, 1 - 1e-12))
            out[kernel] = (H, Rm, Sx, mg, vis.condition_on_misses(fm, fP, pi, missed, mg, log_miss, kernel=kernel))
        a, b = out[True], out[False]
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15)
        for f in ("kappa", "m", "other", "pd", "occ_normal", "side"):
            np.testing.assert_allclose(getattr(a[3], f), getattr(b[3], f), rtol=1e-9, atol=1e-14)
        for x, y in zip(a[4], b[4]):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
        assert (np.abs(b[3].occ_normal).sum(axis=1) > 0).sum() > 20  # pairs on an occlusion edge
        moved = np.abs(b[4][0] - fm).max(axis=1) > 1e-6
        assert moved.sum() > 50  # the misses moved modes


def test_the_compiled_tracker_step_equals_the_numpy_one_to_round_off(building):
    # the margins, the conditioning, the Gaussians, the gate and the measurement update compiled,
    # against numpy: the same pairs, matches, survivors and counts; states to round-off
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    for world in _worlds(building):
        rng = np.random.default_rng(7)
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world), TrackerConfig())
        truth, means, covs = _mixtures(world, rng)
        B, M = means.shape[:2]
        scans = [tr.sensor.sample(t, rng=rng, false_positive_rate=0.5) for t in truth]
        D = max(len(s.ids) for s in scans)
        ids = np.full((B, D), -1)
        z = np.zeros((B, D, 2))
        for b, s in enumerate(scans):
            ids[b, :len(s.ids)], z[b, :len(s.ids)] = s.ids, s.z
        log_w = np.full((B, M), -np.log(M))
        u = rng.uniform([0.0, -0.5], [0.4, 0.5], (B, 2))
        out = []
        for kernel in (False, True):
            tr.use_kernel = kernel
            out.append(tr.step_batch(means, covs, log_w, np.zeros((B, M)), np.ones((B, M), dtype=bool), u, ids, z))
        a, b = out[1], out[0]
        np.testing.assert_array_equal(a[4], b[4])  # the same survivors
        alive = b[4]
        np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(a[1], b[1], rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(a[2][alive], b[2][alive], rtol=1e-9, atol=1e-9)
        for key in ("n_pred", "n_match"):
            np.testing.assert_array_equal(a[5][key], b[5][key])
        np.testing.assert_allclose(a[5]["unexplained"], b[5]["unexplained"], rtol=1e-9, atol=1e-12)
        assert b[5]["n_match"].sum() > 20 and (b[5]["n_pred"] > b[5]["n_match"]).sum() > 20  # hits and misses


@pytest.mark.parametrize("x", [np.linspace(-45, 45, 9001), np.array([-1e3, -38.6, -20.0, -19.99, 6.0, 8.3, 38.6, 1e6])])
def test_the_compiled_normal_tails_are_scipys_to_round_off(x):
    from scipy.special import log_ndtr, ndtr

    from m3p.belief.margins_kernel import _log_ndtr, _ndtr

    np.testing.assert_allclose([_ndtr(v) for v in x], ndtr(x), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose([_log_ndtr(v) for v in x], log_ndtr(x), rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("fused", [False, True])
def test_the_tracker_step_split_over_threads_gives_one_calls_step_to_the_bit(building, monkeypatch, fused):
    # the chain's pair kernels in blocks on threads, the misses' blocks cut at whole modes (a
    # mode's misses are conditioned one after another, so a block edge inside a mode would change
    # its result); or the fused step's blocks of modes, each mode's step its own
    import m3p.jit as jit
    from m3p.belief import step_kernel
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    blocks = []
    real_blocks = step_kernel.blocks_in_threads
    monkeypatch.setattr(step_kernel, "blocks_in_threads", lambda *a: blocks.append(real_blocks(*a)) or blocks[-1])
    monkeypatch.setattr(step_kernel, "ENABLED", fused)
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
    # the fused step ran, once in one block and once in three per world; the chain never
    assert [len(b) for b in blocks] == ([1, 3] * len(_worlds(building)) if fused else [])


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


def test_the_fused_tracker_step_gives_the_kernels_step_to_the_bit(building, monkeypatch):
    # m3p.belief.step_kernel against step_batch's chain of kernels: the same numbers to the bit,
    # over dead modes, weights, divergence times, the accounts of earlier detections, false
    # detections, both finishes and tempers; a scan with two detections of one id in one view
    # (the assignment's conflict) goes to the chain and gives the same
    from m3p.belief import step_kernel
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import TrackerConfig
    from m3p.models import UnicycleModel

    fused = []
    real_step = step_kernel.step
    monkeypatch.setattr(step_kernel, "step", lambda *a: fused.append(real_step(*a)) or fused[-1])
    for world in _worlds(building):
        rng = np.random.default_rng(11)
        tr = MultiHypothesisTracker(UnicycleModel(world.motion), LandmarkSensor(world), TrackerConfig())
        truth, means, covs = _mixtures(world, rng, B=8, M=30)
        B, M = means.shape[:2]
        alive = rng.random((B, M)) < 0.8
        log_w = np.where(alive, rng.normal(0.0, 1.0, (B, M)), -np.inf)
        beta = np.where(rng.random((B, M)) < 0.5, rng.uniform(0.0, 2.0, (B, M)), 0.0)
        u = rng.uniform([0.0, -0.5], [0.4, 0.5], (B, 2))
        misses = None
        for scan in range(3):  # the accounts of one scan's detections carried into the next
            ids, z = _scan_batch(tr, truth, rng)
            if scan == 2:  # a repeated detection: two of one id in one mixture's view
                b, d = np.argwhere(ids >= 0)[0]
                extra = np.full((B, 1), -1)
                extra[b] = ids[b, d]
                ids, z = np.concatenate([ids, extra], 1), np.concatenate([z, z[:, d:d + 1]], 1)
            for finish, temper in ((True, None), (False, 0.7)):
                args = (means, covs, log_w, beta, alive, u, ids, z)
                kw = dict(misses=misses, finish=finish, temper=temper)
                monkeypatch.setattr(step_kernel, "ENABLED", False)
                chain = tr.step_batch(*args, **kw)
                monkeypatch.setattr(step_kernel, "ENABLED", True)
                n = len(fused)
                one = tr.step_batch(*args, **kw)
                assert len(fused) == n + 1 and (scan < 2 or fused[-1] is None)
                _assert_same_step(one, chain)
            means, covs, log_w, beta, alive, aux = chain
            misses = aux["misses"]
            assert chain[5]["n_match"].sum() > 10 and len(misses) > 10  # detections, and their accounts
    assert sum(f is not None for f in fused) >= 8  # most steps fused (random clutter can repeat an id)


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
    compiled = Controller(world.motion, cfg.lookahead, cfg.heading_gain, compiled=True)
    plain = Controller(world.motion, cfg.lookahead, cfg.heading_gain, compiled=False)
    motion = UnicycleModel(world.motion)
    prog = np.zeros(len(rows))
    for _ in range(steps):
        a = compiled.control(x, ps, prog, rows=rows)
        b = plain.control(x, ps, prog, rows=rows)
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
    compiled = Controller(world.motion, 0.3, 1.5, compiled=True)
    plain = Controller(world.motion, 0.3, 1.5, compiled=False)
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
        (ua, pa, da), (ub, pb, db) = compiled.control(est, ps, prog, rows=rows), plain.control(est, ps, prog, rows=rows)
        assert ua.tobytes() == ub.tobytes() and pa.tobytes() == pb.tobytes(), trial
        np.testing.assert_array_equal(da, db)


def test_the_compiled_occupancy_distance_equals_the_numpy_one(building, monkeypatch):
    """OccupancyGrid.signed_distance, compiled and in numpy: the same distances to the bit, for
    points in free cells, in occupied ones, on cell edges and outside the map, and a map whose
    origin is rotated."""
    import m3p.world.occupancy as occupancy

    grid = building.occupancy
    rotated = occupancy.OccupancyGrid(grid.occupied, grid.resolution, (1.0, -2.0, 0.4))
    rng = np.random.default_rng(12)
    for g in (grid, rotated):
        e = g.extent()
        pts = np.column_stack([rng.uniform(e[0] - 0.5, e[2] + 0.5, 20000), rng.uniform(e[1] - 0.5, e[3] + 0.5, 20000)])
        pts[:500] = np.round(pts[:500] / g.resolution) * g.resolution
        monkeypatch.setattr(occupancy, "jit_available", lambda: True)
        a = g.signed_distance(pts)
        monkeypatch.setattr(occupancy, "jit_available", lambda: False)
        b = g.signed_distance(pts)
        assert (a > 0).mean() > 0.3 and (a < 0).any()  # free and not free both met
        np.testing.assert_array_equal(a, b)


def test_the_compiled_prediction_equals_the_numpy_one():
    """UnicycleModel.predict compiled and in numpy: the same poses and covariances to the bit,
    signed zeros included, for any controls (zero, -0.0, both signs) and headings (+-pi)."""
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
        for a, b in zip(m.predict(x, P, u, dt, compiled=False), m.predict(x, P, u, dt, compiled=True)):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(np.signbit(a), np.signbit(b))


def test_the_compiled_collision_grid_gives_numpys_answers(building, monkeypatch):
    """World.in_collision with a clearance grid cached, compiled and in numpy: the same answer
    for every point (by walls, in the open, outside the bounds, for two margins)."""
    import m3p.world.world as world_module

    for world in _worlds(building):
        world.clearance_grid(0.02)
        b = world.bounds
        rng = np.random.default_rng(17)
        pts = np.column_stack([rng.uniform(b[0] - 0.3, b[2] + 0.3, 30000), rng.uniform(b[1] - 0.3, b[3] + 0.3, 30000)])
        for margin in (0.0, 0.05):
            monkeypatch.setattr(world_module, "jit_available", lambda: True)
            a = world.in_collision(pts, margin)
            monkeypatch.setattr(world_module, "jit_available", lambda: False)
            c = world.in_collision(pts, margin)
            assert a.any() and not a.all()
            np.testing.assert_array_equal(a, c)
