"""Direct tests of Alg. 1's break conditions (replan_reason) and of the candidates' scores
(evaluate_candidates): the collision penalty, the weighting by mode weight, the time term."""

import numpy as np
import pytest

from m3p.agent import make_context
from m3p.belief import GaussianMixtureBelief
from m3p.config import Config
from m3p.planning.base import replan_reason
from m3p.planning.infogain import evaluate_candidates
from m3p.planning.policy import BumpRecovery, PathSet
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])
A, B = np.array([1.0, 1.15, 0.0]), np.array([6.0, 1.15, 0.0])


@pytest.fixture(scope="module")
def ctx():
    # a corridor: id 1 twice, the unique id 40 beside the first; a wall just ahead of B
    w = world_from_dict({"bounds": [0, 0, 10, 4], "walls": [[6.25, 0.5, 6.25, 1.8]], "landmarks": [
        {"id": 1, "x": 2.0, "y": 1.0}, {"id": 1, "x": 7.0, "y": 1.0}, {"id": 40, "x": 2.0, "y": 1.3}]})
    return make_context(w, Config(), use_cache=False)


def _belief(weights):
    return GaussianMixtureBelief(np.array([A, B]), np.stack([P0, P0]), np.log(weights), np.zeros(2))


def _forward(mode_pose, d):
    return np.array([mode_pose[:2], mode_pose[:2] + [d, 0.0]])


def test_replan_reasons(ctx):
    b = _belief([0.5, 0.5])
    assert replan_reason(ctx, None, b, b.ids) == "start"
    back = BumpRecovery(np.array([0.2, 0.0]), ctx.world.motion)
    assert replan_reason(ctx, back, b, b.ids[:1]) == ""  # a back-off runs to its end, modes or not
    while not back.finished:
        back.control(b)
    assert replan_reason(ctx, back, b, b.ids) == "backed off"
    safe = ctx.path_policy(int(b.ids[0]), _forward(A, 0.1), 0.0)
    assert replan_reason(ctx, safe, b, b.ids) == ""
    assert replan_reason(ctx, safe, b, b.ids[:1]) == "modes changed"
    # compared by keys (the look-alike place each stands at): two modes of one key are one hypothesis
    assert replan_reason(ctx, safe, b, np.array([7]), keys=np.array([7, 7])) == ""
    assert replan_reason(ctx, safe, b, np.array([7]), keys=np.array([7, 8])) == "modes changed"
    safe.steps = safe.horizon_steps
    assert replan_reason(ctx, safe, b, b.ids) == "horizon"
    # driving mode A 0.5 m on takes mode B into the wall within the look-ahead
    risky = ctx.path_policy(int(b.ids[0]), _forward(A, 0.5), 0.0)
    assert replan_reason(ctx, risky, b, b.ids) == "expected collision"
    assert replan_reason(ctx, risky, b, b.ids, check_collision=False) == ""
    assert replan_reason(ctx, risky, b, np.array([7]), keys=np.array([7, 7])) == "expected collision"  # by ids
    x = A.copy()  # follow it noise-free on mode A's estimate to its end
    for _ in range(200):
        if risky.finished:
            break
        x = ctx.motion.f(x, risky.control(GaussianMixtureBelief.uniform(x[None], P0)))
    assert replan_reason(ctx, risky, b, b.ids) == "policy finished"


def _evaluate(ctx, belief, d, c_fail, time_weight, **kw):
    paths = PathSet.from_paths([_forward(A, d)], [0.0])
    return evaluate_candidates(belief, np.array([0]), paths, ctx.controller, ctx.tracker, ctx.sensor, ctx.world,
                               horizon_steps=ctx.horizon_steps, c_fail=c_fail, time_weight=time_weight, **kw)


@pytest.mark.parametrize("weights", [(0.5, 0.5), (0.8, 0.2), (0.3, 0.7)])
def test_scores_weigh_each_hypothesis_by_its_weight(ctx, weights):
    b = _belief(weights)
    # 0.1 m: the truth at B stops short of the wall by more than two of its mode's deviations
    ev = _evaluate(ctx, b, 0.1, c_fail=0.0, time_weight=0.0)
    w = np.asarray(weights)
    assert ev.removed.shape == (1, 2)
    assert ev.gain[0] == pytest.approx(ev.removed[0] @ w)
    assert ev.score[0] == pytest.approx(ev.gain[0])
    assert ev.removed[0].tolist() == [1.0, 1.0]  # either way the unique landmark tells them apart
    assert ev.collision_prob[0] == 0.0
    # the time term: score falls by time_weight per expected second
    ev_t = _evaluate(ctx, b, 0.1, c_fail=0.0, time_weight=0.5)
    assert ev_t.score[0] == pytest.approx(ev.score[0] - 0.5 * ev.expected_time[0])
    assert ev.expected_time[0] > 0


def test_a_collision_under_one_hypothesis_costs_c_fail_over_its_time_weighted_by_that_hypothesis(ctx):
    w = np.array([0.8, 0.2])
    b = _belief(w)
    far = _evaluate(ctx, b, 0.6, c_fail=0.0, time_weight=0.0)
    hit = _evaluate(ctx, b, 0.6, c_fail=1e6, time_weight=0.0)
    assert far.collision_prob[0] == pytest.approx(0.2)  # only the truth at B meets the wall
    penalty = far.score[0] - hit.score[0]
    dt = ctx.motion.dt
    # c_fail / T with T the collision's step: between c_fail / horizon and c_fail / 1, times w_B
    assert 0.2 * 1e6 / ctx.horizon_steps <= penalty <= 0.2 * 1e6
    steps_to_wall = (6.25 - B[0] - ctx.world.robot_radius) / (ctx.world.motion.max_speed * dt)
    assert penalty == pytest.approx(0.2 * 1e6 / np.ceil(steps_to_wall), rel=0.5)


def test_the_paper_objective_is_the_default_and_an_unknown_one_is_refused(ctx):
    b = _belief([0.6, 0.4])
    gain_only = _evaluate(ctx, b, 0.2, c_fail=0.0, time_weight=0.0)
    assert gain_only.score[0] == pytest.approx(gain_only.gain[0])
    with pytest.raises(ValueError, match="objective"):
        _evaluate(ctx, b, 0.2, c_fail=0.0, time_weight=0.0, objective="rate")


def test_the_counting_estimate_chooses_as_well_as_exact_rollouts_on_small_beliefs():
    """Where rollouts are too costly the gain is estimated by counting hypotheses left
    (m3p.planning.counting). On maze beliefs after initialization (measured, seeds 1-3: the
    estimate's choice has the best exact gain in 2, 97% of it in 1), its choice keeps at
    least 90% of the best exact gain."""
    from m3p.agent import make_context
    from m3p.config import Config
    from m3p.perf import _initialized
    from m3p.planning.counting import estimate_candidates
    from m3p.planning.m3p import M3PPlanner
    from m3p.world import load_world

    world, cfg = load_world("maze"), Config()
    ctx = make_context(world, cfg)
    checked = 0
    for seed in (1, 2, 3):
        pose = world.sample_free(1, rng=np.random.default_rng(seed), margin=0.05)[0]
        agent, _ = _initialized(world, cfg, pose, context=ctx)
        d = M3PPlanner(ctx).plan(agent.belief, rng=np.random.default_rng(0))
        assert not d.estimated  # small beliefs: exact rollouts
        c = d.candidates
        paths = PathSet.from_paths([k.path for k in c], [k.target[2] for k in c])
        est = estimate_candidates(agent.belief, np.array([k.mode for k in c]), paths, ctx.controller, ctx.tracker,
                                  ctx.sensor, ctx.world, horizon_steps=ctx.horizon_steps, c_fail=cfg.planner.c_fail,
                                  time_weight=cfg.planner.time_weight)
        exact_gain = np.array([k.gain for k in c])
        if exact_gain.max() >= 1.0:
            checked += 1
            assert exact_gain[int(np.argmax(est.score))] >= 0.9 * exact_gain.max()
    assert checked >= 2


def test_rollouts_sharing_a_mixture_score_as_rollouts_that_do_not():
    """Rollouts with the same truth and controls so far share one mixture: bit for bit what
    each one stepping its own gives (maze and office beliefs after initialization, random
    weights, with and without the detections' accounts)."""
    import dataclasses

    from m3p.perf import _initialized
    from m3p.planning.m3p import M3PPlanner
    from m3p.world import load_world

    rng = np.random.default_rng(4)
    shared = 0
    evidence = ({}, {}, {"weight_model": "paper"}, {"weight_model": "paper"})  # the paper's: no accounts
    for name, tracker in zip(("maze", "office", "maze", "four-rooms"), evidence):
        world, cfg = load_world(name), Config()
        pose = world.sample_free(1, rng=rng, margin=0.05)[0]
        b = _initialized(world, cfg, pose, context=make_context(world, cfg))[0].belief
        cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, **tracker))
        ctx = make_context(world, cfg)
        if len(b) < 2:
            continue
        b = dataclasses.replace(b, log_weights=np.log(rng.dirichlet(np.ones(len(b)))))
        d = M3PPlanner(ctx).plan(b, rng=np.random.default_rng(0))
        c = d.candidates
        paths = PathSet.from_paths([k.path for k in c], [k.target[2] for k in c])
        ev = [evaluate_candidates(b, np.array([k.mode for k in c]), paths, ctx.controller, ctx.tracker, ctx.sensor,
                                  ctx.world, horizon_steps=ctx.horizon_steps, c_fail=cfg.planner.c_fail,
                                  time_weight=cfg.planner.time_weight, share=s) for s in (True, False)]
        for f in ("score", "gain", "collision_prob", "expected_time", "removed", "final_entropy"):
            np.testing.assert_array_equal(getattr(ev[0], f), getattr(ev[1], f))
        assert ev[0].steps == ev[1].steps
        shared += 1
    assert shared >= 2


def test_large_beliefs_switch_to_the_estimate(ctx):
    from m3p.planning.m3p import M3PPlanner

    b = _belief([0.5, 0.5])
    assert not M3PPlanner(ctx).plan(b, rng=np.random.default_rng(0)).estimated
    import copy

    ctx0 = copy.copy(ctx)
    ctx0.cfg = ctx.cfg.with_(exact_rollout_limit=0)
    d = M3PPlanner(ctx0).plan(b, rng=np.random.default_rng(0))
    assert d.estimated and d.candidates and not d.fallback


def test_a_belief_wider_than_max_planning_modes_is_planned_on_its_heaviest_modes(ctx):
    import copy

    from m3p.planning.m3p import M3PPlanner

    rng = np.random.default_rng(5)
    means = ctx.world.sample_free(12, rng=rng, margin=0.1)
    lw = np.log(np.linspace(1.0, 2.0, 12))
    b = GaussianMixtureBelief(means, np.stack([P0] * 12), lw - np.logaddexp.reduce(lw), np.zeros(12))
    ctx4 = copy.copy(ctx)
    ctx4.cfg = ctx.cfg.with_(max_planning_modes=4)
    d = M3PPlanner(ctx4).plan(b, rng=np.random.default_rng(0))
    heaviest = set(b.ids[np.argsort(-b.log_weights)[:4]].tolist())
    assert d.candidates and not d.fallback and d.n_modes == 12
    assert {c.mode_id for c in d.candidates} <= heaviest


def test_the_scaling_beliefs_put_their_modes_in_free_look_alike_places():
    from m3p.scaling import growth, mode_means
    from m3p.world.generate import rooms_world
    from m3p.world.loader import world_from_dict

    d = rooms_world(8, 8, seed=0)
    w = world_from_dict(d)
    for n in (8, 32, 128, 512):
        m = mode_means(d["start_pose"], n)
        assert m.shape == (n, 3) and not w.in_collision(m[:, :2], margin=0.05).any()
        assert len(np.unique(np.round(m, 6), axis=0)) == n  # n distinct hypotheses
    assert abs(growth([8, 32, 128], [0.1, 1.6, 25.6]) - 2.0) < 1e-9


def test_modes_left_out_of_a_wide_plan_are_priced_for_their_collisions(ctx):
    """A belief wider than max_planning_modes is planned on its heaviest modes; each candidate
    is also priced for the other modes' collisions over collision_check_steps (the window that
    replan_reason watches): weight x c_fail / T for a mode that hits at step T."""
    import copy

    from m3p.planning.m3p import M3PPlanner
    from m3p.planning.safety import unplanned_collisions

    cfg = ctx.cfg
    paths = PathSet.from_paths([_forward(A, 0.8)], [0.0])
    far = B - [1.0, 0.0, 0.0]  # 1.25 m short of the wall: clear for 10 steps at 0.2 m/s
    near = B + [0.05, 0.0, 0.0]  # 0.2 m short of it (the robot's radius is 0.13 m)
    pen, prob = unplanned_collisions(A[None], np.array([far, near]), np.array([0.3, 0.1]), paths, ctx.controller,
                                     ctx.motion, ctx.world, steps=cfg.collision_check_steps, c_fail=cfg.c_fail)
    own, prog, x, hit = A[None].copy(), np.zeros(1), near[None].copy(), 0
    for t in range(1, cfg.collision_check_steps + 1):  # the own mode's controls, replayed from `near`
        u, prog, _ = ctx.controller.control(own, paths, prog)
        own, x = ctx.motion.f(own, u), ctx.motion.f(x, u)
        if not hit and ctx.world.in_collision(x)[0]:
            hit = t
    assert 0 < hit <= cfg.collision_check_steps
    assert prob[0] == pytest.approx(0.1)
    assert pen[0] == pytest.approx(0.1 * cfg.c_fail / hit)
    # in the planner: the wide belief's decision reports collisions over the whole belief
    b = GaussianMixtureBelief(np.array([A, B, near]), np.stack([P0] * 3), np.log([0.5, 0.3, 0.2]), np.zeros(3))
    wide = copy.copy(ctx)
    wide.cfg = cfg.with_(max_planning_modes=2)
    d = M3PPlanner(wide).plan(b, rng=np.random.default_rng(0))
    narrow = M3PPlanner(ctx).plan(b.subset(np.array([0, 1])), rng=np.random.default_rng(0))
    assert d.planned_ids is not None and not d.fallback
    assert max(c.collision_prob for c in d.candidates) >= 0.2 - 1e-9  # some candidate drives `near` into the wall
    assert all(c.collision_prob >= 0.8 * n.collision_prob - 1e-12 for c, n in zip(d.candidates, narrow.candidates))
    assert d.candidates[d.chosen].collision_prob == 0.0  # and the choice avoids it


def test_the_entropy_rate_objective_is_the_entropy_decrease_per_second_less_the_collision_penalty(ctx):
    w = np.array([0.6, 0.4])
    b = _belief(w)
    h0 = -(w * np.log(w)).sum()
    for d in (0.2, 0.6):
        free = _evaluate(ctx, b, d, c_fail=0.0, time_weight=0.0, objective="entropy_rate", rate_offset=1.0)
        assert free.score[0] == pytest.approx((h0 - free.final_entropy[0] @ w) / (free.expected_time[0] + 1.0))
        assert free.score[0] > 0  # the unique landmark is seen either way: the entropy falls
    far = _evaluate(ctx, b, 0.6, c_fail=0.0, time_weight=0.0, objective="entropy_rate")
    hit = _evaluate(ctx, b, 0.6, c_fail=1e6, time_weight=0.0, objective="entropy_rate")
    paper_far = _evaluate(ctx, b, 0.6, c_fail=0.0, time_weight=0.0)
    paper_hit = _evaluate(ctx, b, 0.6, c_fail=1e6, time_weight=0.0)
    # the penalty is the paper's, outside the ratio: a collision is not cheaper for being slow
    assert far.score[0] - hit.score[0] == pytest.approx(paper_far.score[0] - paper_hit.score[0])


def test_local_motions_are_the_free_short_moves_and_turns_that_are_no_detour(ctx):
    from m3p.planning.motions import local_motions, relative_motions

    rel = relative_motions()
    assert rel.shape == (3 + 8 * 3, 3)
    start = np.array([0.6, 1.15, 0.0])  # 0.6 m from the west wall: 1 m back is outside
    got = local_motions(ctx, start)
    kept = {tuple(np.round(r, 6)) for r, _, _ in got}
    assert {(0.0, 0.0, round(a, 6)) for a in (np.pi / 2, np.pi, -np.pi / 2)} <= kept  # turns always
    assert (round(-1.0, 6), 0.0, round(np.pi, 6)) not in kept
    assert len(got) < len(rel)
    for r, goal, path in got:
        assert ctx.grid.is_free(*goal[:2])
        assert np.allclose(path[0], start[:2])
        d = np.hypot(*r[:2])
        if d > 0:
            assert np.allclose(path[-1], goal[:2], atol=ctx.grid.res)
            assert np.hypot(*np.diff(path, axis=0).T).sum() <= 2 * d + 0.2 + 1e-9


def test_m3p_weighs_the_local_motions_beside_its_targets(ctx):
    import dataclasses

    from m3p.planning.m3p import M3PPlanner
    from m3p.planning.motions import local_motions

    b = _belief([0.5, 0.5])

    def planned(local):
        cfg = Config()
        c = make_context(ctx.world, dataclasses.replace(cfg, planner=cfg.planner.with_(local_motions=local)),
                         use_cache=False)
        return M3PPlanner(c).plan(b, rng=np.random.default_rng(0))

    on, off = planned(True), planned(False)
    local = [c for c in on.candidates if "relative_motion" in c.extra]
    assert len(local) == len(local_motions(ctx, b.means[b.best()])) > 0
    assert len(on.candidates) == len(off.candidates) + len(local)
    assert not any("relative_motion" in c.extra for c in off.candidates)
    assert all(c.mode == b.best() for c in local)
