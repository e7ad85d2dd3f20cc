"""The reference policies of ``sb3_irp.policies`` on hand-built worlds, and ``evaluate --policy`` on the envs.

Hand-built worlds: a straight road, the ego and participants moving at constant velocity (the
predictions are exact), simulated with perfect tracking by the world model itself (the ego follows the
chosen plan for one policy step, then the policy re-plans).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_irp.policies import LaneKeeperPolicy, LatticePolicy, RandomPolicy, ZeroPolicy, goal_of, lane_centres, make_policy
from sb3_irp.policies.lattice import select
from sb3_irp.world import advance, ego_collides, is_offroad, plan, reward
from sb3_irp.world import layout as L
from sb3_irp.world.layout import EGO_D, EGO_S, EGO_S_DOT, OTH_LENGTH, OTH_WIDTH, WorldSpec

SPEC = WorldSpec()
V_DES = 13.89
#: road vector: lanes centred at -4, 0 (target) and 4 m
ROAD3 = np.array([V_DES, V_DES, -6.0, 6.0, 1000.0, 4.0], dtype=np.float32)
#: two lanes: 0 (target) and 4 m
ROAD2 = np.array([V_DES, V_DES, -2.0, 6.0, 1000.0, 4.0], dtype=np.float32)


def ego_state(s: float = 0.0, d: float = 0.0, v: float = V_DES) -> np.ndarray:
    return np.array([s, d, 0.0, 0.0, v, 0.0, 0.0, 5.0, 2.0], dtype=np.float32)


def make_world(ego: np.ndarray, cars: list[tuple[float, float, float]], road: np.ndarray, spec: WorldSpec = SPEC) -> dict:
    """World with participants ``(s, d, v_s)`` predicted at constant velocity over the spec's horizon."""
    k, h = spec.max_others, spec.prediction_steps
    others = np.zeros((k, h + 1, 7), dtype=np.float32)
    mask = np.zeros(k, dtype=np.float32)
    order = sorted(cars, key=lambda c: abs(c[0] - float(ego[EGO_S])))[:k]
    for i, (s, d, v) in enumerate(order):
        t = spec.dt * np.arange(h + 1)
        others[i, :, 0] = s + v * t
        others[i, :, 1] = d
        others[i, :, 3], others[i, :, 4], others[i, :, 5] = 5.0, 2.0, v
        mask[i] = 1.0
    return {"ego": ego.astype(np.float32), "others": others, "mask": mask, "road": road}


def simulate(policy, ego: np.ndarray, cars: list[tuple[float, float, float]], road: np.ndarray, steps: int):
    """Closed loop on the world model: ``(egos [steps+1, 9], goals [steps, 4], collided)``."""
    policy.reset(0)
    egos, goals, collided = [ego], [], False
    cars = [list(c) for c in cars]
    for _ in range(steps):
        w = make_world(egos[-1], [tuple(c) for c in cars], road)
        a = policy.act(w, SPEC)
        assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)
        g = goal_of(a, w, SPEC)
        goals.append(g)
        nxt = advance(w["ego"], plan(w["ego"], g), np.float32(SPEC.dt))
        for c in cars:
            c[0] += c[2] * SPEC.dt
        now = make_world(nxt, [tuple(c) for c in cars], road)
        collided |= bool(ego_collides(nxt, now["others"][:, 0], now["mask"]))
        egos.append(np.asarray(nxt, dtype=np.float32))
    return np.stack(egos), np.stack(goals), collided


# ---------------------------------------------------------------------------------------------- lattice
def test_lattice_passes_a_parked_car_in_the_free_lane():
    """A parked car 35 m ahead in the ego's lane, one free lane to the left (+4 m): the lattice moves into
    it, passes the car beside it without touching, and does not stop; the lane keeper stops behind it."""
    cars = [(35.0, 0.0, 0.0)]
    egos, goals, collided = simulate(LatticePolicy(), ego_state(), cars, ROAD2, 60)
    assert not collided
    beside = np.abs(egos[:, EGO_S] - 35.0) < 5.0  # the cars' boxes overlap longitudinally
    assert beside.any() and np.all(egos[beside, EGO_D] > 2.0)  # in the free lane's half of the road
    # the safety margins are kept: the ego never touches the parked car's box grown by them
    pol = LatticePolicy()
    grown = make_world(egos[0], cars, ROAD2)
    grown["others"][..., OTH_LENGTH] += 2 * pol.margin_s
    grown["others"][..., OTH_WIDTH] += 2 * pol.margin_d
    assert not np.any(ego_collides(egos, grown["others"][None, :, 0], grown["mask"][None]))
    assert egos[-1, EGO_S] > 50.0 and egos[:, EGO_S_DOT].min() > 5.0
    assert goals[:10, 1].max() > 2.0  # it chose the free lane early, not a stop
    # with both neighbours free it also passes, on either side
    egos3, _, collided3 = simulate(LatticePolicy(), ego_state(), cars, ROAD3, 60)
    assert not collided3 and np.all(np.abs(egos3[np.abs(egos3[:, EGO_S] - 35.0) < 5.0, EGO_D]) > 2.0)
    # the cautious driver brakes to a standstill behind it instead
    egos_lk, goals_lk, collided_lk = simulate(LaneKeeperPolicy(), ego_state(), cars, ROAD2, 100)
    assert not collided_lk and np.all(goals_lk[:, 1] == 0.0)
    assert egos_lk[-1, EGO_S] < 35.0 - 5.0 and abs(float(egos_lk[-1, EGO_S_DOT])) < 0.5


def test_lattice_keeps_the_lane_at_the_desired_speed_on_a_free_road():
    """No obstacle: every decision aims at the target lane's centre and the desired speed, from a slow start
    too; the ego ends at ``V_DES`` on the lane centre."""
    egos, goals, collided = simulate(LatticePolicy(), ego_state(v=V_DES), [], ROAD3, 30)
    assert not collided
    np.testing.assert_allclose(goals[:, 1], 0.0, atol=1e-5)
    np.testing.assert_allclose(goals[:, 3], V_DES, atol=1e-3)
    assert np.abs(egos[:, EGO_D]).max() < 1e-3 and np.abs(egos[:, EGO_S_DOT] - V_DES).max() < 1e-2
    egos, goals, _ = simulate(LatticePolicy(), ego_state(v=6.0, d=1.0), [], ROAD3, 80)
    assert abs(float(egos[-1, EGO_D])) < 0.05 and abs(float(egos[-1, EGO_S_DOT]) - V_DES) < 0.3


def brute_force(policy: LatticePolicy, world: dict, actions: np.ndarray, spec: WorldSpec = SPEC):
    """Per candidate and per step, the obvious loop: ``(returns, collides, first_end)`` with the same margins
    (a fixed one plus the time headway at the ego's speed of that step), the goal region and the cruise
    value at the horizon's end."""
    h = world["others"].shape[1] - 1
    goal_s, tol = float(world["road"][L.ROAD_GOAL_S]), spec.success_lateral_tolerance
    rets, cols, ends = [], [], []
    for a in actions:
        e0 = world["ego"]
        p = plan(e0, goal_of(a, world, spec))
        prev, ret, end = e0, 0.0, h
        for k in range(1, h + 1):
            e = advance(e0, p, np.float32(k * spec.dt))
            others = world["others"][:, k].copy()
            others[:, OTH_LENGTH] += 2 * (policy.margin_s + policy.headway * abs(float(e[L.EGO_S_DOT])))
            others[:, OTH_WIDTH] += 2 * policy.margin_d
            r, c, o = reward(prev, e, others, world["mask"], world["road"], spec)
            assert bool(c) == bool(ego_collides(e, others, world["mask"]))
            assert bool(o) == bool(is_offroad(e, world["road"]))
            off_goal = prev[L.EGO_S] < goal_s <= e[L.EGO_S] and abs(float(e[L.EGO_D])) > tol
            ret += policy.gamma ** (k - 1) * float(r)
            prev = e
            if c or o or off_goal:
                end = k - 1
                break
        if end == h and policy.tail:
            cruise = prev.copy()
            if goal_s - cruise[L.EGO_S] > policy.return_time * abs(float(cruise[L.EGO_S_DOT])):
                cruise[L.EGO_D] = 0.0
            cruise[[L.EGO_D_DOT, L.EGO_D_DDOT, L.EGO_S_DDOT]] = 0.0
            r, _, _ = reward(cruise, cruise, np.zeros((1, 7), np.float32), np.zeros(1, np.float32), world["road"], spec)
            ret += policy.gamma**h * float(r) / (1 - policy.gamma)
        rets.append(ret)
        cols.append(end < h)
        ends.append(end)
    return np.array(rets), np.array(cols), np.array(ends)


def random_world(seed: int) -> dict:
    """Five participants around the ego at random positions (near the three lane centres) and speeds."""
    rng = np.random.default_rng(seed)
    lanes = rng.choice([-4.0, 0.0, 4.0], size=5) + rng.uniform(-0.5, 0.5, size=5)
    cars = [(float(rng.uniform(-15, 45)), float(lanes[i]), float(rng.uniform(0, 16))) for i in range(5)]
    return make_world(ego_state(v=float(rng.uniform(5, 15)), d=float(rng.uniform(-1, 1))), cars, ROAD3)


@pytest.mark.parametrize("seed", range(4))
def test_lattice_never_picks_a_rejected_plan_while_a_free_one_exists(seed):
    """Random crowded worlds: the batched scores equal a per-candidate, per-step loop over the same
    candidates, and the chosen action is a plan the collision check accepts whenever there is one (else
    the latest-colliding one)."""
    world = random_world(seed)
    pol = LatticePolicy()
    cands = pol.candidates(world, SPEC)
    assert cands.shape == (3 * 5 * 8, 4)
    s = pol.score(world, SPEC, cands)
    rets, cols, ends = brute_force(pol, world, cands)
    np.testing.assert_array_equal(s.collides, cols)
    np.testing.assert_array_equal(s.first_end, ends)
    np.testing.assert_allclose(s.returns, rets, rtol=1e-4, atol=1e-3)
    a = pol.act(world, SPEC)
    chosen = int(np.flatnonzero(np.all(cands == a, axis=1))[0])
    if (~cols).any():
        assert not cols[chosen] and rets[chosen] == pytest.approx(rets[~cols].max(), abs=1e-3)
    else:
        assert ends[chosen] == ends.max()


def test_the_worlds_above_mix_free_and_rejected_plans():
    """The random worlds of the previous test exercise both branches (some plans collide, some are free)."""
    mixed = 0
    for seed in range(4):
        world = random_world(seed)
        s = LatticePolicy().score(world, SPEC, LatticePolicy().candidates(world, SPEC))
        mixed += bool(s.collides.any() and (~s.collides).any())
    assert mixed >= 2


def test_select_prefers_free_plans_then_the_latest_collision():
    h = 30
    assert select(np.array([5.0, 1.0, 9.0]), np.array([h, h, 3]), h) == 0  # 9.0 collides
    assert select(np.array([5.0, 1.0, 9.0]), np.array([4, 10, 10]), h) == 2  # all collide: latest, then best
    assert select(np.array([5.0, 7.0, 1.0]), np.array([4, 10, 10]), h) == 1


def test_lattice_inflates_boxes_under_uncertainty():
    """With ``inflate_observation`` (the env's ``uncertainty``) a plan that passes a car with a small gap in
    the plain check collides with the Minkowski-inflated boxes; every plan rejected without it stays rejected."""
    spec_up = WorldSpec(inflate_observation=True)
    world = make_world(ego_state(v=10.0), [(8.0, 3.3, 10.0), (-10.0, -4.0, 12.0)], ROAD3)
    pol = LatticePolicy()
    cands = pol.candidates(world, SPEC)
    plain = pol.score(world, SPEC, cands).collides
    inflated = pol.score(world, spec_up, cands).collides
    assert np.all(inflated[plain]) and inflated.sum() > plain.sum()


def test_lattice_continuation_repeats_the_last_plan():
    """The keep-plan candidate re-plans toward the previous goal with ``dt`` less time: from the state the last
    plan reached, its plan is the rest of the last one (Bellman)."""
    pol = LatticePolicy()
    w0 = make_world(ego_state(v=9.0), [(30.0, 0.0, 0.0)], ROAD2)
    a0 = pol.act(w0, SPEC)
    g0 = goal_of(a0, w0, SPEC)
    p0 = plan(w0["ego"], g0)
    w1 = make_world(np.asarray(advance(w0["ego"], p0, np.float32(SPEC.dt))), [(30.0, 0.0, 0.0)], ROAD2)
    keep = pol.continuation(w1, SPEC)
    assert keep is not None
    p1 = plan(w1["ego"], goal_of(keep, w1, SPEC))
    taus = np.linspace(0.0, 2.0, 9, dtype=np.float32)
    np.testing.assert_allclose(advance(w1["ego"], p1, taus), advance(w0["ego"], p0, taus + np.float32(SPEC.dt)), atol=2e-3)
    pol.reset(1)
    assert pol.continuation(w1, SPEC) is None


def test_lane_centres_and_policy_errors():
    np.testing.assert_allclose(lane_centres(ROAD3), [-4.0, 0.0, 4.0])
    np.testing.assert_allclose(lane_centres(np.array([V_DES, V_DES, -10.0, 2.0, 100.0, 4.0])), [-8.0, -4.0, 0.0])
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        make_policy("nope")
    with pytest.raises(ValueError, match="gamma"):
        LatticePolicy(gamma=0.0)
    with pytest.raises(ValueError, match="margins"):
        LatticePolicy(margin_d=-1.0)


def test_zero_and_random_policies():
    w = make_world(ego_state(), [], ROAD3)
    assert np.all(ZeroPolicy().act(w, SPEC) == 0.0)
    p = RandomPolicy()
    p.reset(5)
    first = np.stack([p.act(w, SPEC) for _ in range(50)])
    p.reset(5)
    again = np.stack([p.act(w, SPEC) for _ in range(50)])
    np.testing.assert_array_equal(first, again)
    assert first.min() < -0.8 and first.max() > 0.8 and np.all(np.abs(first) <= 1.0)


# ---------------------------------------------------------------------------------------------- evaluate --policy
gym = pytest.importorskip("gymnasium")


def hand_rolled(name: str, env_id: str, seeds: list[int]) -> list[tuple[str, float, int]]:
    import envs

    env = gym.make(env_id)
    spec = env.unwrapped.world_spec
    policy = make_policy(name)
    out = []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        policy.reset(seed)
        total, n, done = 0.0, 0, False
        while not done:
            _, r, terminated, truncated, info = env.step(policy.act(info["world"], spec))
            total += float(r)
            n += 1
            done = terminated or truncated
        out.append((envs.episode_outcome(info), total, n))
    return out


@pytest.mark.parametrize(
    "name,env_id", [("random", "irp-traffic-v0"), ("lane_keeper", "irp-overtake-v0"), ("lattice", "irp-obstacles-v0")]
)
def test_evaluate_policy_equals_a_hand_rolled_loop(name, env_id, tmp_path):
    """``evaluate --policy`` runs the same seeded episodes as a plain loop: same outcomes, returns and lengths;
    the JSON carries the rates and their Wilson intervals, written without a leftover temporary file."""
    from sb3_irp.evaluate import evaluate

    out = tmp_path / "sub" / "e.json"
    summary = evaluate(["--policy", name, "--env", env_id, "-n", "2", "--seed", "20000", "-o", str(out), "--no-progress"])
    ref = hand_rolled(name, env_id, [20000, 20001])
    got = [(e["outcome"], e["return"], e["length"]) for e in summary["per_episode"]]
    assert [g[0] for g in got] == [r[0] for r in ref] and [g[2] for g in got] == [r[2] for r in ref]
    np.testing.assert_allclose([g[1] for g in got], [r[1] for r in ref], rtol=1e-6)
    data = json.loads(out.read_text())
    assert data["policy"] == name and data["env"] == env_id and data["seeds"] == [20000, 20001]
    assert data["success_rate"] == np.mean([r[0] == "is_success" for r in ref])
    lo, hi = data["success_ci"]
    assert 0.0 <= lo <= data["success_rate"] <= hi <= 1.0
    assert sorted(p.name for p in out.parent.iterdir()) == ["e.json"]


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--policy", "nope", "--env", "irp-traffic-v0"], "unknown --policy 'nope'"),
        (["--policy", "zero", "--env", "irp-trafic-v0"], "unknown --env 'irp-trafic-v0'"),
        (["--policy", "zero", "--env", "irp-traffic-v0", "-n", "0"], "-n/--episodes must be a positive"),
        (["--policy", "zero"], "--policy needs --env"),
        (["--policy", "zero", "--env", "irp-traffic-v0", "--env-kwargs", "config:{'action':'control'}"], "goal actions"),
    ],
)
def test_evaluate_policy_bad_input_is_one_line(argv, message, capsys, tmp_path):
    from sb3_irp import evaluate

    with pytest.raises(SystemExit) as exc:
        evaluate.main([*argv, "-o", str(tmp_path / "x.json"), "--no-progress"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "x.json").exists()


def test_wilson_interval_brackets_the_rate():
    from sb3_irp.evaluate import wilson

    lo, hi = wilson(0, 30)
    assert lo == 0.0 and 0.10 < hi < 0.13  # the rule of three's neighbour, 3.8 / 33.8
    lo, hi = wilson(15, 30)
    assert lo == pytest.approx(0.3315, abs=1e-3) and hi == pytest.approx(0.6685, abs=1e-3)
