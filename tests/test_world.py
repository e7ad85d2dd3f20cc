"""World model against slow, obvious references (numpy solves, shapely polygons, loops)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.polynomial.polynomial as P
import pytest
import torch
from shapely.geometry import Polygon
from world_reference import reference_observation

from sb3_irp.world import (
    action_from_goal,
    advance,
    boxes_overlap,
    cruise_value,
    evaluate,
    features,
    follow_value,
    goal_from_action,
    inflate_size,
    observe,
    plan,
    reward,
)
from sb3_irp.world import layout as L
from sb3_irp.world.layout import WorldSpec

SPEC = WorldSpec()
#: a 3-lane road seen from the middle lane (speed limit, v_des, D_MIN, D_MAX, goal s, lane width)
ROAD = np.array([13.89, 13.89, -6.0, 6.0, 300.0, 4.0])


def random_ego(rng: np.random.Generator, n: int) -> np.ndarray:
    ego = np.zeros((n, L.EGO_DIM))
    ego[:, L.EGO_S] = rng.uniform(0, 200, n)
    ego[:, L.EGO_D] = rng.uniform(-3, 3, n)
    ego[:, L.EGO_D_DOT] = rng.uniform(-1, 1, n)
    ego[:, L.EGO_D_DDOT] = rng.uniform(-1, 1, n)
    ego[:, L.EGO_S_DOT] = rng.uniform(0, 15, n)
    ego[:, L.EGO_S_DDOT] = rng.uniform(-2, 2, n)
    ego[:, L.EGO_HEADING] = rng.uniform(-0.3, 0.3, n)
    ego[:, L.EGO_LENGTH] = 5.0
    ego[:, L.EGO_WIDTH] = 2.0
    return ego


def reference_quintic(x0, v0, a0, xT, vT, aT, T) -> np.ndarray:
    """Solve the 6x6 boundary-value system directly."""
    A = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, T, T**2, T**3, T**4, T**5],
            [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
            [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
        ]
    )
    return np.linalg.solve(A, np.array([x0, v0, a0, xT, vT, aT]))


def test_planner_matches_linear_solve_and_hits_boundaries():
    rng = np.random.default_rng(0)
    n = 200
    ego = random_ego(rng, n)
    goal = goal_from_action(rng.uniform(-1, 1, (n, 4)), ego, ROAD, SPEC)
    p = plan(ego, goal)
    for i in range(n):
        T = goal[i, L.G_T]
        ref_lon = reference_quintic(*ego[i, [L.EGO_S, L.EGO_S_DOT, L.EGO_S_DDOT]], goal[i, L.G_S], goal[i, L.G_S_DOT], 0.0, T)
        ref_lat = reference_quintic(*ego[i, [L.EGO_D, L.EGO_D_DOT, L.EGO_D_DDOT]], goal[i, L.G_D], 0.0, 0.0, T)
        np.testing.assert_allclose(p.lon[i], ref_lon, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p.lat[i], ref_lat, rtol=1e-9, atol=1e-9)
    start = evaluate(p, np.zeros(n))
    end = evaluate(p, goal[:, L.G_T])
    np.testing.assert_allclose(
        start[:, [L.P_S, L.P_S_DOT, L.P_S_DDOT]], ego[:, [L.EGO_S, L.EGO_S_DOT, L.EGO_S_DDOT]], atol=1e-6
    )
    np.testing.assert_allclose(
        start[:, [L.P_D, L.P_D_DOT, L.P_D_DDOT]], ego[:, [L.EGO_D, L.EGO_D_DOT, L.EGO_D_DDOT]], atol=1e-6
    )
    np.testing.assert_allclose(end[:, L.P_S], goal[:, L.G_S], atol=1e-6)
    np.testing.assert_allclose(end[:, L.P_S_DOT], goal[:, L.G_S_DOT], atol=1e-6)
    np.testing.assert_allclose(end[:, L.P_D], goal[:, L.G_D], atol=1e-6)
    np.testing.assert_allclose(end[:, [L.P_S_DDOT, L.P_D_DOT, L.P_D_DDOT]], 0.0, atol=1e-6)


def squared_jerk(coeffs: np.ndarray, T: float, n: int = 4001) -> float:
    t = np.linspace(0.0, T, n)
    jerk = np.polyval(np.polyder(coeffs[::-1], 3), t)
    return float(np.trapezoid(jerk**2, t))


def test_quintic_is_jerk_optimal():
    """Adding any polynomial with zero boundary values (pos/vel/acc at 0 and T) adds jerk."""
    rng = np.random.default_rng(1)
    ego = random_ego(rng, 20)
    goal = goal_from_action(rng.uniform(-1, 1, (20, 4)), ego, ROAD, SPEC)
    p = plan(ego, goal)
    for i in range(20):
        T = float(goal[i, L.G_T])
        for c in (p.lon[i], p.lat[i]):
            base = squared_jerk(c, T)
            for _ in range(3):
                # t^3 (T - t)^3 * (a + b t) vanishes with its first two derivatives at 0 and T
                bump = P.polymul(P.polymul([0, 0, 0, 1], P.polypow([T, -1], 3)), rng.normal(size=2))
                bump = bump * rng.uniform(0.01, 0.1)  # ascending coefficients, degree 7
                for t in (0.0, T):
                    np.testing.assert_allclose([P.polyval(t, P.polyder(bump, m)) for m in range(3)], 0.0, atol=1e-9)
                perturbed = np.pad(c, (0, 2)) + bump
                assert squared_jerk(perturbed, T) > base


def test_past_horizon_holds_goal_state_and_bellman_replan():
    rng = np.random.default_rng(2)
    ego = random_ego(rng, 50)
    goal = goal_from_action(rng.uniform(-1, 1, (50, 4)), ego, ROAD, SPEC)
    p = plan(ego, goal)
    T = goal[:, L.G_T]
    late = evaluate(p, T + 2.0)
    np.testing.assert_allclose(late[:, L.P_D], goal[:, L.G_D], atol=1e-6)
    np.testing.assert_allclose(late[:, L.P_S], goal[:, L.G_S] + 2.0 * goal[:, L.G_S_DOT], atol=1e-6)
    np.testing.assert_allclose(late[:, [L.P_S_DDOT, L.P_S_DDDOT, L.P_D_DOT, L.P_D_DDOT, L.P_D_DDDOT]], 0.0, atol=1e-9)
    # re-plan from the state at 0.4 s toward the same goal with the remaining time: same trajectory
    mid = advance(ego, p, np.full(50, 0.4))
    goal2 = goal.copy()
    goal2[:, L.G_T] -= 0.4
    p2 = plan(mid, goal2)
    tau = np.linspace(0.0, 0.5, 6)[:, None]
    np.testing.assert_allclose(evaluate(p2, tau), evaluate(p, tau + 0.4), atol=1e-6)


def test_state_after_one_step_is_affine_in_the_goal_along_d_s_v():
    """Why an IRP target is affine along d, s and v (``results/archive/investigation_log.md``, section 11): for a
    fixed ``T`` the quintics' coefficients are linear in the goal, and ``goal_from_action`` is affine in each
    of the actions' d, s and v components (the others held), so the ego after one ``dt`` along the plan is
    an affine function of that component. Along ``T`` it is not (second differences far from 0)."""
    rng = np.random.default_rng(7)
    n, values = 40, np.linspace(-1.0, 1.0, 5)
    ego = random_ego(rng, n)
    base = rng.uniform(-0.9, 0.9, (n, 4))
    fields = [L.EGO_S, L.EGO_D, L.EGO_D_DOT, L.EGO_D_DDOT, L.EGO_S_DOT, L.EGO_S_DDOT]
    second_diff = {}
    for j in range(4):
        states = []
        for v in values:
            a = base.copy()
            a[:, j] = v
            states.append(advance(ego, plan(ego, goal_from_action(a, ego, ROAD, SPEC)), np.full(n, SPEC.dt))[:, fields])
        states = np.stack(states, axis=1)  # [n, 5, fields]
        second_diff[j] = np.abs(states[:, 2:] - 2.0 * states[:, 1:-1] + states[:, :-2]).max()
        spread = np.abs(states[:, -1] - states[:, 0]).max()
        assert spread > 1e-3, j  # the action does move the state
    for j in (1, 2, 3):
        assert second_diff[j] < 1e-9, (j, second_diff[j])
    assert second_diff[0] > 1e-4


def test_action_goal_roundtrip_and_clipping():
    rng = np.random.default_rng(3)
    ego = random_ego(rng, 100)
    a = rng.uniform(-1, 1, (100, 4))
    np.testing.assert_allclose(action_from_goal(goal_from_action(a, ego, ROAD, SPEC), ego, ROAD, SPEC), a, atol=1e-9)
    g = goal_from_action(np.full((1, 4), 3.0), ego[:1], ROAD, SPEC)
    np.testing.assert_allclose(g, goal_from_action(np.ones((1, 4)), ego[:1], ROAD, SPEC))
    assert SPEC.actions.t_min <= g[0, L.G_T] <= SPEC.actions.t_max


def shapely_box(b: np.ndarray) -> Polygon:
    x, y, h, length, width = b
    c, s = math.cos(h), math.sin(h)
    pts = [
        (x + c * u - s * v, y + s * u + c * v)
        for u, v in ((length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2), (length / 2, -width / 2))
    ]
    return Polygon(pts)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_collision_matches_shapely(backend):
    rng = np.random.default_rng(4)
    n = 3000
    a = np.column_stack(
        [
            rng.uniform(-4, 4, n),
            rng.uniform(-3, 3, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(1, 6, n),
            rng.uniform(0.5, 3, n),
        ]
    )
    b = np.column_stack(
        [
            rng.uniform(-4, 4, n),
            rng.uniform(-3, 3, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(1, 6, n),
            rng.uniform(0.5, 3, n),
        ]
    )
    ref = np.array([shapely_box(a[i]).intersects(shapely_box(b[i])) for i in range(n)])
    got = boxes_overlap(a, b) if backend == "numpy" else boxes_overlap(torch.tensor(a), torch.tensor(b)).numpy()
    assert 0.2 < ref.mean() < 0.8  # both outcomes are well represented
    assert (got == ref).mean() > 0.999  # shapely and SAT may disagree only on touching boxes
    margin = np.array([shapely_box(a[i]).distance(shapely_box(b[i])) for i in range(n)])
    assert np.all((got == ref) | (margin < 1e-9))


def reference_features(ego, others, mask, road, spec):
    sc = spec.scales
    out = [
        ego[L.EGO_D] / sc.position_d,
        ego[L.EGO_D_DOT] / sc.lateral_velocity,
        ego[L.EGO_D_DDOT] / sc.acceleration,
        ego[L.EGO_S_DOT] / sc.velocity,
        ego[L.EGO_S_DDOT] / sc.acceleration,
        ego[L.EGO_HEADING] / sc.heading,
        road[L.ROAD_SPEED_LIMIT] / sc.speed_limit,
        ego[L.EGO_LENGTH] / sc.length,
        ego[L.EGO_WIDTH] / sc.width,
        (road[L.ROAD_D_MAX] - ego[L.EGO_D]) / sc.position_d,
        (ego[L.EGO_D] - road[L.ROAD_D_MIN]) / sc.position_d,
    ]
    for k in range(len(mask)):
        o = others[k]
        if mask[k] > 0.5:
            out += [
                (o[L.OTH_S] - ego[L.EGO_S]) / sc.position_s,
                (o[L.OTH_D] - ego[L.EGO_D]) / sc.position_d,
                o[L.OTH_HEADING] / sc.heading,
                o[L.OTH_LENGTH] / sc.length,
                o[L.OTH_WIDTH] / sc.width,
                (o[L.OTH_V_S] - ego[L.EGO_S_DOT]) / sc.velocity,
                o[L.OTH_V_D] / sc.lateral_velocity,
                1.0,
            ]
        else:
            out += [0.0] * L.OTHER_FEATURES
    return np.clip(np.array(out), -sc.clip, sc.clip)


def random_scene(rng, n, k=5):
    ego = random_ego(rng, n)
    others = np.zeros((n, k, L.OTHER_DIM))
    others[..., L.OTH_S] = ego[:, None, L.EGO_S] + rng.uniform(-30, 60, (n, k))
    others[..., L.OTH_D] = rng.uniform(-5, 5, (n, k))
    others[..., L.OTH_HEADING] = rng.uniform(-0.3, 0.3, (n, k))
    others[..., L.OTH_LENGTH] = rng.uniform(4, 5, (n, k))
    others[..., L.OTH_WIDTH] = rng.uniform(1.8, 2.1, (n, k))
    others[..., L.OTH_V_S] = rng.uniform(0, 14, (n, k))
    others[..., L.OTH_V_D] = rng.uniform(-1, 1, (n, k))
    mask = (rng.uniform(size=(n, k)) < 0.6).astype(float)
    others = others * mask[..., None]
    road = np.tile([13.89, 13.89, -6.0, 6.0, 300.0, 4.0], (n, 1))
    return ego, others, mask, road


def test_features_match_reference_and_backends():
    rng = np.random.default_rng(5)
    ego, others, mask, road = random_scene(rng, 64)
    got = features(ego, others, mask, road, SPEC)
    assert got.shape == (64, SPEC.obs_dim)
    for i in range(64):
        np.testing.assert_allclose(got[i], reference_features(ego[i], others[i], mask[i], road[i], SPEC), atol=1e-12)
    t = features(*(torch.tensor(x) for x in (ego, others, mask, road)), SPEC)
    np.testing.assert_allclose(t.numpy(), got, atol=1e-12)
    # an empty slot is distinguishable from a car sitting exactly on the ego
    ego1, others1, mask1, road1 = ego[:1].copy(), others[:1].copy(), np.zeros((1, 5)), road[:1]
    empty = features(ego1, others1 * 0, mask1, road1, SPEC)
    others1[0, 0, [L.OTH_S, L.OTH_D]] = ego1[0, [L.EGO_S, L.EGO_D]]
    mask1[0, 0] = 1
    assert not np.allclose(empty, features(ego1, others1, mask1, road1, SPEC))


@pytest.mark.parametrize("inflate", [False, True])
def test_observe_matches_slow_reference_batched_and_compiled(inflate):
    """``observe`` (the one ``f``) on a batch x horizon of worlds with 8 participant slots, K = 3, a 25 m
    sensor range, present participants in random slots: numpy and torch (eager and compiled) equal the
    per-sample reference (``sorted`` by distance); the batch holds dropped participants (range and K),
    exact ties (broken by participant order) and centres at exactly ``sensor_range``."""
    spec = WorldSpec(max_others=3, world_slots=8, sensor_range=25.0, inflate_observation=inflate)
    rng = np.random.default_rng(7)
    b, h, n = 16, 4, 8
    ego, others, mask, road = random_scene(rng, b * h, k=n)
    ego, others, mask, road = (x.reshape(b, h, *x.shape[1:]) for x in (ego, others, mask, road))
    others[0, 0, 1] = others[0, 0, 5] = others[0, 0, 0] + 1.0  # a tie, nearest to the ego: slot 1 sorts first
    others[0, 0, [1, 5], L.OTH_S] = ego[0, 0, L.EGO_S] + 1.0
    others[0, 0, [1, 5], L.OTH_D] = ego[0, 0, L.EGO_D] + 3.5
    mask[0, 0, [1, 5]] = 1.0
    mask[1, 0] = 0.0  # two participants: one exactly at the range, one 1 um beyond it
    ego[1, 0, [L.EGO_S, L.EGO_D]] = [100.0, 0.5]  # exact differences
    others[1, 0, 2, [L.OTH_S, L.OTH_D]] = ego[1, 0, [L.EGO_S, L.EGO_D]] + [25.0, 0.0]
    others[1, 0, 3, [L.OTH_S, L.OTH_D]] = ego[1, 0, [L.EGO_S, L.EGO_D]] + [0.0, -25.000001]
    mask[1, 0, [2, 3]] = 1.0
    ego_cov, others_cov = (c[:h, :2, :2] for c in spec.covariances())
    ego_c, others_c = ego_cov[None], others_cov[None, :, None]  # per step, broadcast over batch (and slots)
    got = observe(ego, others, mask, road, spec, ego_c, others_c)
    assert got.shape == (b, h, spec.obs_dim)
    dropped = 0
    for i in range(b):
        for k in range(h):
            world = (ego[i, k], others[i, k], mask[i, k], road[i, k])
            ref, order = reference_observation(*world, spec, ego_cov[k], others_cov[k])
            np.testing.assert_allclose(got[i, k], ref, atol=1e-12, err_msg=f"{i} {k}")
            dropped += int(mask[i, k].sum()) - len(order)
    assert dropped > 20
    _, order = reference_observation(ego[0, 0], others[0, 0], mask[0, 0], road[0, 0], spec)
    assert order[:2] == [1, 5]  # the tie
    assert reference_observation(ego[1, 0], others[1, 0], mask[1, 0], road[1, 0], spec)[1] == [2]
    args = [torch.as_tensor(x) for x in (ego, others, mask, road, ego_c, others_c)]
    t = observe(*args[:4], spec, *args[4:])
    np.testing.assert_allclose(t.numpy(), got, atol=1e-12)
    compiled = torch.compile(lambda *a: observe(*a[:4], spec, *a[4:]), dynamic=False)
    np.testing.assert_allclose(compiled(*args).numpy(), got, atol=1e-12)
    # the slot order of the world does not matter
    perm = rng.permutation(n)
    perm_args = (ego, others[:, :, perm], mask[:, :, perm], road, spec, ego_c, others_c)
    shuffled = observe(*perm_args)
    unique = np.ones(b, dtype=bool)
    unique[0] = False  # the tie is broken by participant order
    np.testing.assert_allclose(shuffled[unique], got[unique], atol=1e-12)


def test_reward_matches_loop_reference():
    rng = np.random.default_rng(6)
    ego, others, mask, road = random_scene(rng, 256)
    ego_next = random_ego(rng, 256)
    ego_next[:, L.EGO_S] = ego[:, L.EGO_S] + rng.uniform(0, 2, 256)
    ego_next[:, L.EGO_D] = rng.uniform(-7, 7, 256)
    # a quarter plans lateral accelerations no car drives (a far goal reached quickly): the penalty floor
    ego_next[:64, L.EGO_D_DDOT] = rng.choice([-1.0, 1.0], 64) * rng.uniform(20, 80, 64)
    r, col, off = reward(ego, ego_next, others, mask, road, SPEC)
    w = SPEC.reward
    boxes = lambda e: np.array([e[L.EGO_S], e[L.EGO_D], e[L.EGO_HEADING], e[L.EGO_LENGTH], e[L.EGO_WIDTH]])  # noqa: E731
    n_col = n_floored = 0
    for i in range(256):
        e0, e1 = ego[i], ego_next[i]
        ref_col = any(
            mask[i, k] > 0.5
            and shapely_box(boxes(e1)).intersects(
                shapely_box(others[i, k, [L.OTH_S, L.OTH_D, L.OTH_HEADING, L.OTH_LENGTH, L.OTH_WIDTH]])
            )
            for k in range(5)
        )
        ref_off = not (-6.0 <= e1[L.EGO_D] <= 6.0)
        penalties = (
            w.lat_acc * abs(e1[L.EGO_D_DDOT])
            + w.lat_jerk * abs(e1[L.EGO_D_DDOT] - e0[L.EGO_D_DDOT]) / SPEC.dt
            + w.long_acc * abs(e1[L.EGO_S_DDOT])
            + w.long_jerk * abs(e1[L.EGO_S_DDOT] - e0[L.EGO_S_DDOT]) / SPEC.dt
            + w.d * abs(e1[L.EGO_D])
            + w.v * abs(e1[L.EGO_S_DOT] - 13.89)
        )
        # a step that ends the episode pays its outcome; one on the road the bonus and the floored penalties
        going_on = w.no_collision * np.exp(max(penalties, w.penalty_floor) / w.no_collision)
        ref = w.collision if ref_col else w.offroad if ref_off else going_on
        assert col[i] == ref_col and off[i] == ref_off
        assert r[i] == pytest.approx(ref, abs=1e-9)
        n_col += ref_col
        n_floored += (penalties < w.penalty_floor) and not (ref_col or ref_off)
    assert 0 < n_col < 256 and 0 < off.sum() < 256
    assert 0 < n_floored < 256  # the floor is exercised, and it is not all there is
    rt, _, _ = reward(*(torch.tensor(x) for x in (ego, ego_next, others, mask, road)), SPEC)
    np.testing.assert_allclose(rt.numpy(), r, atol=1e-9)
    # the paper's reward (no floor): penalties on every step, terminal ones included, unbounded below
    raw = dataclasses.replace(SPEC, reward=dataclasses.replace(SPEC.reward, penalty_floor=None))
    r_raw, _, _ = reward(ego, ego_next, others, mask, road, raw)
    assert np.all(r_raw <= r + 1e-12)  # exp(x) >= 1 + x on the road; an ending's penalties are dropped
    assert np.min(r_raw) < min(w.collision, w.offroad) - 1.0  # below anything the floored reward pays


def test_cruise_value_closed_form_and_backends():
    """``cruise_value``: at ``v_des`` in the target lane it is ``no_collision / (1 - gamma)``; elsewhere the
    per-row value of the penalty sum written out (lateral offset and speed deficit only: the end state is
    steady), with the car moved to ``d = 0`` only where ``return_time`` at its speed still fits before the
    goal, and ``offroad / (1 - gamma)`` off the road; numpy and torch agree."""
    rng = np.random.default_rng(12)
    n, gamma, back = 512, 0.98, 3.0
    ego = random_ego(rng, n)
    ego[:, L.EGO_D] = rng.uniform(-7, 7, n)
    ego[:, L.EGO_S] = rng.uniform(200, 300, n)  # the goal at 300 m: some rows have no room to return
    road = np.broadcast_to(ROAD, (n, ROAD.shape[0]))
    v = cruise_value(ego, road, SPEC, gamma, back)
    w = SPEC.reward
    moved = 0
    for i in range(n):
        e = ego[i]
        d = 0.0 if 300.0 - e[L.EGO_S] > back * abs(e[L.EGO_S_DOT]) else e[L.EGO_D]
        moved += d == 0.0
        if not -6.0 <= d <= 6.0:
            ref = w.offroad
        else:
            penalties = w.d * abs(d) + w.v * abs(e[L.EGO_S_DOT] - 13.89)
            ref = w.no_collision * np.exp(max(penalties, w.penalty_floor) / w.no_collision)
        assert v[i] == pytest.approx(ref / (1 - gamma), rel=1e-9), i
    assert 0 < moved < n and np.sum(v < 0) > 0
    vt = cruise_value(torch.tensor(ego), torch.tensor(road), SPEC, gamma, back)
    np.testing.assert_allclose(vt.numpy(), v, rtol=1e-12)
    steady = np.zeros(L.EGO_DIM)
    steady[[L.EGO_S_DOT, L.EGO_LENGTH, L.EGO_WIDTH]] = 13.89, 5.0, 2.0
    assert float(cruise_value(steady, ROAD, SPEC, gamma)) == pytest.approx(w.no_collision / (1 - gamma))


def reference_follow_value(e, others, mask, road, gamma, back=3.0):
    """``follow_value`` of one ego, written out: leaders by a loop, the three continuations by name."""
    w = SPEC.reward

    def steady(d, v):  # one step's reward of steady driving, nobody around
        if not road[L.ROAD_D_MIN] <= d <= road[L.ROAD_D_MAX]:
            return w.offroad
        penalties = w.d * abs(d) + w.v * abs(v - road[L.ROAD_V_DES])
        return w.no_collision * math.exp(max(penalties, w.penalty_floor) / w.no_collision)

    def leader(lane):  # (centre gap, speed, length) of the nearest present car ahead within half a lane
        best = None
        for o, m in zip(others, mask, strict=True):
            ahead = o[L.OTH_S] - e[L.EGO_S]
            if m > 0.5 and ahead > 0 and abs(o[L.OTH_D] - lane) < road[L.ROAD_LANE_WIDTH] / 2:
                if best is None or ahead < best[0]:
                    best = (ahead, o[L.OTH_V_S], o[L.OTH_LENGTH])
        return best

    g = 1.0 - gamma
    d, v, room = e[L.EGO_D], abs(e[L.EGO_S_DOT]), road[L.ROAD_GOAL_S] - e[L.EGO_S]
    own = leader(d)
    v_a = v if own is None else min(v, max(own[1], 0.0))
    in_target = abs(d) < road[L.ROAD_LANE_WIDTH] / 2
    values = [steady(0.0 if in_target and room > back * v_a else d, v_a) / g]  # stay
    if not in_target:
        target = leader(0.0)
        v_behind = v_a if target is None else min(v_a, max(target[1], 0.0))
        if room > back * v_behind:
            values.append(steady(0.0, v_behind) / g)  # back behind the target lane's leader
        if target is not None and v_a - target[1] > 1e-3:  # past it, then back
            t_past = max(target[0] + (target[2] + e[L.EGO_LENGTH]) / 2, 0.0) / (v_a - target[1])
            if room > v_a * (t_past + back):
                n = t_past / SPEC.dt
                values.append((steady(d, v_a) * (1 - gamma**n) + gamma**n * steady(0.0, v_a)) / g)
    return max(values)


def test_follow_value_matches_reference_and_reduces_to_cruise_value():
    """``follow_value`` against the written-out reference on random scenes (numpy and torch); with nobody
    present it is the free road's ``cruise_value``; behind a slower leader in the target lane it is the
    leader's speed's value, and a car one lane over that closes on it is worth more than following it."""
    rng = np.random.default_rng(13)
    n, gamma = 400, 0.98
    ego, others, mask, road = random_scene(rng, n, k=6)
    ego[:, L.EGO_D] = rng.choice([-4.0, 0.0, 4.0], n) + rng.uniform(-1.5, 1.5, n)
    ego[:, L.EGO_S] = rng.uniform(0, 280, n)
    others[..., L.OTH_S] = ego[:, None, L.EGO_S] + rng.uniform(-20, 40, (n, 6))
    others[..., L.OTH_D] = rng.choice([-4.0, 0.0, 4.0], (n, 6)) + rng.uniform(-0.5, 0.5, (n, 6))
    v = follow_value(ego, others, mask, road, SPEC, gamma)
    ref = np.array([reference_follow_value(ego[i], others[i], mask[i], road[i], gamma) for i in range(n)])
    np.testing.assert_allclose(v, ref, rtol=1e-9, atol=1e-9)
    vt = follow_value(*(torch.tensor(x) for x in (ego, others, mask, road)), SPEC, gamma)
    np.testing.assert_allclose(vt.numpy(), v, rtol=1e-12)
    free = cruise_value(ego, road, SPEC, gamma)
    np.testing.assert_allclose(follow_value(ego, others, np.zeros_like(mask), road, SPEC, gamma), free, rtol=1e-9)
    assert np.sum(v < free - 1e-6) > n // 10  # leaders cost value (more only where slowing down behind one
    # lets a car near the goal get back into its lane in time, which the free road's value does not try)
    # one lane of traffic: a leader at 5 m/s 15 m ahead in the target lane
    e = np.zeros(L.EGO_DIM)
    e[[L.EGO_S_DOT, L.EGO_LENGTH, L.EGO_WIDTH]] = 10.0, 5.0, 2.0
    lead = np.zeros((1, L.OTHER_DIM))
    lead[0, [L.OTH_S, L.OTH_LENGTH, L.OTH_WIDTH, L.OTH_V_S]] = 15.0, 5.0, 2.0, 5.0
    one = np.ones(1)
    behind = float(follow_value(e, lead, one, ROAD, SPEC, gamma))
    e_follow = e.copy()
    e_follow[L.EGO_S_DOT] = 5.0
    assert behind == pytest.approx(float(cruise_value(e_follow, ROAD, SPEC, gamma)))
    beside = e.copy()
    beside[L.EGO_D] = 4.0
    passing = float(follow_value(beside, lead, one, ROAD, SPEC, gamma))
    assert passing > behind and passing < float(cruise_value(e, ROAD, SPEC, gamma))


def test_no_ending_pays_more_than_going_on():
    """The reward's bounds: every step on the road pays >= 0 and every ending pays <= the bootstrap's lower
    clip, so no target can rank leaving the road or crashing above staying (the default reward)."""
    from sb3_irp.irp.irp import max_return, min_return

    rng = np.random.default_rng(11)
    ego, others, mask, road = random_scene(rng, 2048)
    ego_next = random_ego(rng, 2048)
    ego_next[:, L.EGO_S] = ego[:, L.EGO_S] + rng.uniform(0, 2, 2048)
    ego_next[:, L.EGO_D] = rng.uniform(-7, 7, 2048)
    ego_next[:, L.EGO_D_DDOT] = rng.normal(0, 30, 2048)
    ego_next[:, L.EGO_S_DOT] = rng.uniform(0, 20, 2048)
    r, col, off = reward(ego, ego_next, others, mask, road, SPEC)
    ended = col | off
    assert 0 < ended.sum() < 2048
    w, gamma = SPEC.reward, 0.99
    lo, hi = min_return(SPEC, gamma), max_return(SPEC, gamma)
    assert np.all(r[~ended] > 0.0) and np.all(r[~ended] <= w.no_collision)
    assert np.all(r[ended] <= lo)  # every ending pays at most the lowest value a continuation is clipped to
    assert lo == pytest.approx(min(w.collision, w.offroad)) and hi == pytest.approx(w.no_collision / (1 - gamma))
    # strictly decreasing in a penalty, also where the linear sum is far below -no_collision (a slow car)
    slow = ego_next.copy()
    slow[:, L.EGO_S_DOT] = rng.uniform(0.5, 3.0, 2048)
    slow[:, L.EGO_D_DDOT] = rng.uniform(-1.0, 1.0, 2048)  # drivable plans: above the floor
    slower = slow.copy()
    slower[:, L.EGO_S_DOT] -= 0.5
    r1, c1, o1 = reward(ego, slow, others, mask, road, SPEC)
    r2, c2, o2 = reward(ego, slower, others, mask, road, SPEC)
    on = ~(c1 | o1 | c2 | o2)
    assert on.sum() > 100 and np.all(r2[on] < r1[on])


def test_inflation_equals_ellipse_support():
    """Inflated half-extent = max over the confidence ellipse of its extent along the box axis."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        a = rng.normal(size=(2, 2))
        cov = a @ a.T + 0.01 * np.eye(2)
        h = rng.uniform(-np.pi, np.pi)
        length, width = inflate_size(np.array(4.0), np.array(2.0), np.array(h), cov, 2.0)
        phi = np.linspace(0, 2 * np.pi, 20001)
        ellipse = 2.0 * np.linalg.cholesky(cov) @ np.stack([np.cos(phi), np.sin(phi)])
        u, n = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
        assert length == pytest.approx(4.0 + 2 * np.max(u @ ellipse), rel=1e-6)
        assert width == pytest.approx(2.0 + 2 * np.max(n @ ellipse), rel=1e-6)


def test_torch_world_arrays_keep_fields_contiguous_with_the_values_of_a_plain_stack():
    """``stack_fields`` changes only the memory layout of torch results: the world functions give the
    values of the numpy path (plain row-major stacks; to 1e-12 in float64: torch's vectorised and
    numpy's ``atan2``, ``sin`` ... differ in the last bit), and each field of their torch outputs is one
    contiguous block (what lets a compiled re-planning step vectorise over the batch)."""
    from sb3_irp.common.envs import random_worlds
    from sb3_irp.world import inflate_ego

    rng = np.random.default_rng(3)
    w = random_worlds(64, SPEC, rng)
    action = rng.uniform(-1, 1, (64, 4))
    cov = SPEC.covariances()[0][3][:2, :2]
    arrays = {
        "ego": w["ego"].astype(np.float64),
        "others": w["others"][:, :, 1].astype(np.float64),
        "mask": w["mask"].astype(np.float64),
        "road": w["road"].astype(np.float64),
        "action": action,
        "cov": cov,
        "tau": np.float64(0.3),
    }

    def pipeline(x):
        ego, road = x["ego"], x["road"]
        p = plan(ego, goal_from_action(x["action"], ego, road, SPEC))
        ego1 = advance(ego, p, x["tau"])
        seen = inflate_ego(ego1, x["cov"], 2.0)
        return {"lon": p.lon, "ego1": ego1, "seen": seen, "obs": features(seen, x["others"], x["mask"], road, SPEC)}

    fields_outermost = pipeline({k: torch.as_tensor(v) for k, v in arrays.items()})
    row_major = pipeline(arrays)
    for name, x in fields_outermost.items():
        np.testing.assert_allclose(x.numpy(), row_major[name], rtol=1e-12, atol=1e-12, err_msg=name)
        assert row_major[name].flags.c_contiguous and not x.is_contiguous(), name
        assert all(x[..., i].is_contiguous() for i in range(x.shape[-1])), name


def test_goal_range_is_the_drivable_width():
    """Every lateral goal keeps the whole car on the road, whatever lane the road is seen from; ``a_d = 0``
    is the target lane's centre, ``a_d = +-1`` the two ends of the drivable width (capped at ``d_max``)."""
    from sb3_irp.world import goal_range_d

    rng = np.random.default_rng(12)
    w = SPEC.actions
    for lane in range(3):  # a 3-lane road seen from each lane: D_MIN, D_MAX relative to that lane's centre
        road = np.array([13.89, 13.89, -2.0 - 4.0 * lane, 10.0 - 4.0 * lane, 300.0, 4.0])
        ego = random_ego(rng, 400)
        a = rng.uniform(-1.2, 1.2, (400, 4))
        d = goal_from_action(a, ego, road, SPEC)[:, L.G_D]
        half = 0.5 * ego[:, L.EGO_WIDTH]
        assert np.all(d - half >= road[2] + w.edge_margin - 1e-9) and np.all(d + half <= road[3] - w.edge_margin + 1e-9)
        assert np.all(np.abs(d) <= w.d_max + 1e-9)
        lo, hi = goal_range_d(ego, road, SPEC)
        for a_d, expected in ((-1.0, lo), (0.0, np.zeros(400)), (1.0, hi)):
            act = np.zeros((400, 4))
            act[:, 1] = a_d
            np.testing.assert_allclose(goal_from_action(act, ego, road, SPEC)[:, L.G_D], expected, atol=1e-12)
        # monotone in a_d, and the inverse recovers the action
        grid = np.linspace(-1, 1, 41)
        acts = np.zeros((41, 4))
        acts[:, 1] = grid
        dg = goal_from_action(acts, ego[:1].repeat(41, 0), road, SPEC)
        assert np.all(np.diff(dg[:, L.G_D]) > 0)
        np.testing.assert_allclose(action_from_goal(dg, ego[:1].repeat(41, 0), road, SPEC), acts, atol=1e-9)
    # the edge lanes: one side reaches the neighbouring lane, the other stops at the road edge
    ego = random_ego(rng, 1)
    ego[:, L.EGO_WIDTH] = 1.8
    lo, hi = goal_range_d(ego, np.array([13.89, 13.89, -2.0, 10.0, 300.0, 4.0]), SPEC)
    assert float(lo[0]) == pytest.approx(-2.0 + 0.9 + w.edge_margin) and float(hi[0]) == pytest.approx(w.d_max)
