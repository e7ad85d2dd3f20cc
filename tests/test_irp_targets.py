"""Batched RP / IRP / UP targets against a slow per-sample reference, and the uncertainty propagation."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch as th
from filterpy.kalman import KalmanFilter
from world_reference import reference_observation

from sb3_irp.common.envs import random_worlds
from sb3_irp.irp.buffer import WorldReplayBufferSamples
from sb3_irp.irp.targets import TargetBuilder
from sb3_irp.world import advance, follow_value, goal_from_action, inflate_size, inflate_world, plan, reward
from sb3_irp.world import layout as L
from sb3_irp.world.layout import OTH_V_D, OTH_V_S, UncertaintyModel, WorldSpec, process_noise, transition_matrix

th.set_num_threads(1)
GAMMA = 0.97


class MlpActor(th.nn.Module):
    """Deterministic tanh actor with SB3's call signature (``actor(obs) -> action in [-1, 1]``)."""

    def __init__(self, obs_dim: int, gen: th.Generator, scale: float):
        super().__init__()
        self.net = th.nn.Sequential(th.nn.Linear(obs_dim, 32), th.nn.ReLU(), th.nn.Linear(32, 4), th.nn.Tanh())
        with th.no_grad():
            for p in self.parameters():
                p.copy_(scale * th.randn(p.shape, generator=gen))

    def forward(self, obs):
        return self.net(obs)


class MlpCritics(th.nn.Module):
    """``n`` critics with SB3's call signature (``critic(obs, action) -> tuple of [B, 1]``)."""

    def __init__(self, obs_dim: int, gen: th.Generator, n: int = 1):
        super().__init__()
        self.qs = th.nn.ModuleList(
            th.nn.Sequential(th.nn.Linear(obs_dim + 4, 32), th.nn.ReLU(), th.nn.Linear(32, 1)) for _ in range(n)
        )
        with th.no_grad():
            for p in self.parameters():
                p.copy_(0.3 * th.randn(p.shape, generator=gen))

    def forward(self, obs, action):
        x = th.cat([obs, action], dim=1)
        return tuple(q(x) for q in self.qs)


def make_nets(spec: WorldSpec, seed: int = 0, double: bool = True, n_critics: int = 1, scale: float = 0.5):
    """Random target actor/critic. float64 by default: the IRP loop feeds actions back 30 times, and the
    float32 rounding of a batched vs a batch-of-one matmul (~1e-7) is amplified by a random policy's
    gains; in float64 both agree to ~1e-12. (SB3's own policies always cast observations to float32.)"""
    gen = th.Generator().manual_seed(seed)
    actor, critic = MlpActor(spec.obs_dim, gen, scale), MlpCritics(spec.obs_dim, gen, n_critics)
    return (actor.double(), critic.double()) if double else (actor, critic)


def make_samples(spec: WorldSpec, n: int, seed: int = 0, dtype=th.float64) -> WorldReplayBufferSamples:
    rng = np.random.default_rng(seed)
    w = random_worlds(n, spec, rng, dtype=np.float64)
    obs = np.zeros((n, spec.obs_dim))
    actions = rng.uniform(-1.0, 1.0, (n, 4))
    rewards = rng.normal(0.3, 0.5, (n, 1))
    dones = (rng.uniform(size=(n, 1)) < 0.1).astype(np.float64)

    def t(x):
        return th.as_tensor(x, dtype=dtype)

    return WorldReplayBufferSamples(
        t(obs), t(actions), t(obs), t(dones), t(rewards), None, t(w["ego"]), t(w["others"]), t(w["mask"]), t(w["road"])
    )


def reference_target(
    samples,
    i,
    actor,
    critic,
    spec,
    gamma,
    prediction,
    uncertainty,
    h,
    replan_steps=1,
    value_max=float("inf"),
    value_min=-float("inf"),
    orders=None,
    candidates=None,
    input_inflation="propagated",
    floor=None,
):
    """Plain-Python, one sample, one step at a time, numpy float64 world functions (paper's Algorithm 1;
    with ``replan_steps = c > 1`` the plan in force is kept for ``c`` steps before pi' re-plans; the
    bootstrap value is ``max(min(Q', value_max), value_min)``). Observations of predicted step ``k`` by
    the slow reference ``f`` (sorted by distance at ``k``); ``orders``, a list, receives the participants
    each observation fed to a network holds (slot order); ``candidates [M, 4]``: the greedy bootstrap's
    actions, the bootstrap value is then the best of ``pi'`` and them, before the clip). With
    ``input_inflation="observed"`` the observations fed to the networks inflate the boxes of step ``k``
    with the covariances of step 0, the collision checks with those of step ``k``). ``floor="cruise"``: the
    bootstrap value is at least the value of cruising on from the (collision-check) ego at ``h``, steady and
    moved to ``d = 0`` if 3 s at its speed fit before the goal, on an empty road, for ever; ``"follow"``: at
    least ``follow_value`` of that ego among the seen participants at ``h`` (tested against its own
    written-out reference in ``test_world.py``).)"""
    ego0 = samples.ego[i].numpy()
    others = samples.others[i].numpy()  # [N, H+1, 7]
    mask = samples.mask[i].numpy()
    road = samples.road[i].numpy()
    a0 = samples.actions[i].numpy()
    r0 = float(samples.rewards[i, 0])
    if samples.dones[i, 0] > 0.5:
        return r0
    ego_cov, others_cov = spec.covariances()
    static_cov = spec.static_covariances()
    k_sigma = spec.uncertainty.k_sigma
    dt = spec.dt
    # participants at rest at t (UncertaintyModel.static_speed) take the covariances without process noise
    rest = [math.hypot(o[0, OTH_V_S], o[0, OTH_V_D]) < spec.uncertainty.static_speed for o in others]

    def seen(ego, k, net=False):
        """World at predicted step k as g (or, ``net``, the networks) see it (inflated under UP)."""
        oth = others[:, k]
        c = 0 if net and input_inflation == "observed" else k  # the covariances' step
        if uncertainty:
            e_seen, _ = inflate_world(ego, oth, ego_cov[c], others_cov[c], k_sigma)
            o_seen = [inflate_world(ego, oth[j : j + 1], ego_cov[c], (static_cov if rest[j] else others_cov)[c], k_sigma)[1]
                      for j in range(len(oth))]  # fmt: skip
            return e_seen, np.concatenate(o_seen, axis=0)
        return ego, oth

    def f(ego, oth):
        obs, order = reference_observation(ego, oth, mask, road, spec)
        if orders is not None:
            orders.append(order)
        return obs

    def pi(obs):
        with th.no_grad():
            return actor(th.as_tensor(obs, dtype=th.float64)[None])[0].double().numpy()

    def q(obs):
        with th.no_grad():
            o = th.as_tensor(obs, dtype=th.float64)[None]
            best = float(th.cat(critic(o, actor(o)), dim=1).min())
            for a in [] if candidates is None else candidates:
                best = max(best, float(th.cat(critic(o, th.as_tensor(a, dtype=th.float64)[None]), dim=1).min()))
            return max(min(best, value_max), value_min)

    p0 = plan(ego0, goal_from_action(a0, ego0, road, spec))
    egos = [ego0]
    if prediction == "rp":
        for k in range(1, h + 1):
            egos.append(advance(ego0, p0, np.float64(k * dt)))
    else:
        ego = advance(ego0, p0, np.float64(dt))
        egos.append(ego)
        p, start, since = p0, ego0, 1  # the plan in force, where it was made, steps followed so far
        for k in range(1, h):
            if since == replan_steps:
                e_seen, o_seen = seen(ego, k, net=True)
                a = pi(f(e_seen, o_seen))
                p, start, since = plan(ego, goal_from_action(a, ego, road, spec)), ego, 0
            since += 1
            ego = advance(start, p, np.float64(since * dt))
            egos.append(ego)
    y = r0
    for k in range(1, h):
        e_next, o_next = seen(egos[k + 1], k + 1)
        r, collided, offroad = reward(egos[k], e_next, o_next, mask, road, spec)
        y += gamma**k * float(r)
        if collided or offroad:
            return y
    e_seen, o_seen = seen(egos[h], h, net=True)
    value = q(f(e_seen, o_seen))
    if floor == "follow":
        e, o = seen(egos[h], h)
        value = max(value, float(follow_value(e, o, mask, road, spec, gamma)))
    if floor == "cruise":
        e = seen(egos[h], h)[0].copy()
        if road[L.ROAD_GOAL_S] - e[L.EGO_S] > 3.0 * abs(e[L.EGO_S_DOT]):
            e[L.EGO_D] = 0.0
        e[[L.EGO_D_DOT, L.EGO_D_DDOT, L.EGO_S_DDOT]] = 0.0
        r_cruise, _, _ = reward(e, e, np.zeros((1, L.OTHER_DIM)), np.zeros(1), road, spec)
        value = max(value, float(r_cruise) / (1.0 - gamma))
    return y + gamma**h * value


def _observed_at(samples, i, spec, k) -> list[int]:
    """The participants the (real) observation of sample ``i``'s world at ``t`` holds."""
    w = [x[i].numpy() for x in (samples.ego, samples.others, samples.mask, samples.road)]
    return reference_observation(w[0], w[1][:, k], w[2], w[3], spec)[1]


@pytest.mark.parametrize(
    "prediction,uncertainty,h,c",
    [
        ("rp", False, 30, 1),
        ("irp", False, 30, 1),
        ("irp", True, 30, 1),
        ("rp", True, 20, 1),
        ("irp", False, 1, 1),
        ("irp", True, 2, 1),
        ("irp", False, 30, 5),
        ("irp", True, 30, 7),
        ("irp", False, 20, 20),
    ],
)
def test_batched_targets_match_reference(prediction, uncertainty, h, c):
    """6 participant slots, K = 3 observed, 25 m sensor range: the observations of predicted steps
    reorder and drop participants (asserted), as the env's observations would."""
    spec = WorldSpec(max_others=3, world_slots=6, sensor_range=25.0, inflate_observation=uncertainty)
    actor, critic = make_nets(spec)
    samples = make_samples(spec, 48, seed=1)
    builder = TargetBuilder(spec, GAMMA, prediction, uncertainty, h, dtype=th.float64, replan_steps=c)
    with th.no_grad():
        out = builder(samples, actor, critic)
    ref, changed = [], 0
    for i in range(48):
        orders = []
        ref.append(reference_target(samples, i, actor, critic, spec, GAMMA, prediction, uncertainty, h, c, orders=orders))
        seen0 = _observed_at(samples, i, spec, 0)
        changed += any(order != seen0 for order in orders)
    ref = np.array(ref)
    if h >= 20:
        assert changed >= 5  # observations at predicted steps differ from the slots of t
    np.testing.assert_allclose(out.target[:, 0].numpy(), ref, rtol=1e-5, atol=1e-5)
    # the decomposition adds up, terminals are r_t
    total = samples.rewards[:, 0] + out.predicted_return + out.bootstrap
    np.testing.assert_allclose(out.target[:, 0].double().numpy(), total.numpy(), rtol=1e-6, atol=1e-5)
    done = samples.dones[:, 0] > 0.5
    assert done.any() and th.equal(out.valid, ~done)
    if h >= 20:
        # the batch exercises both branches of the termination mask
        assert 0 < int(out.ended_collision.sum()) < int(out.valid.sum())


@pytest.mark.parametrize("prediction,h,c", [("irp", 30, 1), ("irp", 30, 5), ("rp", 20, 1)])
def test_observed_input_inflation_matches_reference(prediction, h, c):
    """``input_inflation="observed"``: the networks see the step-0 inflation at every predicted step, the
    collision checks the propagated one; the targets equal the reference's and differ from the paper's form."""
    spec = WorldSpec(max_others=3, world_slots=6, sensor_range=25.0, inflate_observation=True)
    actor, critic = make_nets(spec)
    samples = make_samples(spec, 48, seed=2)
    out = {}
    for inflation in ("observed", "propagated"):
        builder = TargetBuilder(spec, GAMMA, prediction, True, h, dtype=th.float64, replan_steps=c,
                                input_inflation=inflation)  # fmt: skip
        with th.no_grad():
            out[inflation] = builder(samples, actor, critic)
    ref = [reference_target(samples, i, actor, critic, spec, GAMMA, prediction, True, h, c, input_inflation="observed")
           for i in range(48)]  # fmt: skip
    np.testing.assert_allclose(out["observed"].target[:, 0].numpy(), ref, rtol=1e-5, atol=1e-5)
    if prediction == "rp":  # the same plan and boxes in the collision checks; IRP's re-plans see other inputs
        assert th.equal(out["observed"].ended_collision, out["propagated"].ended_collision)
    valid = out["observed"].valid
    assert not th.allclose(out["observed"].obs_h[valid], out["propagated"].obs_h[valid])
    with pytest.raises(ValueError, match="input_inflation"):
        TargetBuilder(spec, GAMMA, prediction, True, h, input_inflation="step0")
    with pytest.raises(ValueError, match="needs uncertainty"):
        TargetBuilder(WorldSpec(), GAMMA, prediction, False, h, input_inflation="observed")


@pytest.mark.parametrize("prediction,h", [("irp", 30), ("rp", 20)])
def test_class_aware_uncertainty_targets_match_reference(prediction, h):
    """``static_speed = 4`` m/s marks about a third of the random participants as parked: their boxes grow
    with the covariances without process noise, the others' with the shared model, as in the per-participant
    reference; the targets differ from the shared model's (the classes matter in this batch)."""
    spec = WorldSpec(max_others=3, world_slots=6, sensor_range=25.0, inflate_observation=True,
                     uncertainty=UncertaintyModel(static_speed=4.0))  # fmt: skip
    shared = WorldSpec(max_others=3, world_slots=6, sensor_range=25.0, inflate_observation=True)
    actor, critic = make_nets(spec)
    samples = make_samples(spec, 48, seed=3)
    speed = th.hypot(samples.others[:, :, 0, OTH_V_S], samples.others[:, :, 0, OTH_V_D])
    present = samples.mask > 0.5
    assert 0 < int((present & (speed < 4.0)).sum()) < int(present.sum())
    with th.no_grad():
        out = TargetBuilder(spec, GAMMA, prediction, True, h, dtype=th.float64)(samples, actor, critic)
        base = TargetBuilder(shared, GAMMA, prediction, True, h, dtype=th.float64)(samples, actor, critic)
    ref = [reference_target(samples, i, actor, critic, spec, GAMMA, prediction, True, h) for i in range(48)]
    np.testing.assert_allclose(out.target[:, 0].numpy(), np.array(ref), rtol=1e-5, atol=1e-5)
    assert float((out.target - base.target).abs().max()) > 1e-3
    # fewer predicted collisions with the parked cars' smaller boxes, never more
    assert int(out.ended_collision.sum()) <= int(base.ended_collision.sum())


@pytest.mark.parametrize("prediction", ["rp", "irp"])
def test_greedy_bootstrap_matches_reference(prediction):
    """``bootstrap_candidates = 3``: the bootstrap value is the best of ``pi'(o_H)`` and the three drawn
    actions (minimum over critics each, then clipped), as the per-sample reference computes it with the
    same candidates; it never lowers a target, and raises some."""
    spec = WorldSpec()
    actor, critic = make_nets(spec)
    samples = make_samples(spec, 32, seed=4)
    h, m = 10, 3
    builder = TargetBuilder(spec, GAMMA, prediction, False, h, dtype=th.float64, bootstrap_candidates=m, value_max=30.0)
    th.manual_seed(0)
    drawn = builder.draw_candidates(32, th.device("cpu"))
    assert drawn.shape == (m * 32, 4) and float(drawn.abs().max()) <= 1.0 and float(drawn.std()) > 0.4
    builder.draw_candidates = lambda batch, device: drawn.double()
    plain = TargetBuilder(spec, GAMMA, prediction, False, h, dtype=th.float64, value_max=30.0)
    with th.no_grad():
        out, base = builder(samples, actor, critic), plain(samples, actor, critic)
    ref = [
        reference_target(samples, i, actor, critic, spec, GAMMA, prediction, False, h, value_max=30.0,
                         candidates=drawn[i::32].double().numpy())
        for i in range(32)
    ]  # fmt: skip
    np.testing.assert_allclose(out.target[:, 0].numpy(), np.array(ref), rtol=1e-5, atol=1e-5)
    assert bool((out.target >= base.target - 1e-9).all()) and float((out.target - base.target).max()) > 1e-3
    with pytest.raises(ValueError, match="bootstrap_candidates"):
        TargetBuilder(spec, GAMMA, prediction, False, h, bootstrap_candidates=-1)


@pytest.mark.parametrize(
    "prediction,uncertainty,floor",
    [("rp", False, "cruise"), ("irp", False, "cruise"), ("irp", True, "cruise"), ("rp", False, "follow"),
     ("irp", True, "follow")],
)  # fmt: skip
def test_bootstrap_floor_matches_reference(prediction, uncertainty, floor):
    """``bootstrap_floor="cruise"`` / ``"follow"``: the bootstrap value is ``max(clip(Q'), V(e_H))``, as the
    per-sample reference computes it from the world at the horizon's end; it never lowers a target, raises
    some and leaves others (``floored`` flags exactly the raised ones among the bootstrapped); the value is
    that of the seen (inflated) ego (and participants) under UP; bad names are refused."""
    spec = WorldSpec(inflate_observation=uncertainty)
    actor, small = make_nets(spec)

    def critic(obs, action):  # values of either side of the cruise value (0 to 16.7 at gamma 0.97)
        return tuple(12.0 * q for q in small(obs, action))

    critic.parameters = small.parameters
    samples = make_samples(spec, 48, seed=5)
    h = 10
    kw = dict(dtype=th.float64, value_max=30.0, value_min=-5.0)
    floored = TargetBuilder(spec, GAMMA, prediction, uncertainty, h, bootstrap_floor=floor, **kw)
    plain = TargetBuilder(spec, GAMMA, prediction, uncertainty, h, **kw)
    with th.no_grad():
        out, base = floored(samples, actor, critic), plain(samples, actor, critic)
    ref = [
        reference_target(samples, i, actor, critic, spec, GAMMA, prediction, uncertainty, h, value_max=30.0,
                         value_min=-5.0, floor=floor)
        for i in range(48)
    ]  # fmt: skip
    np.testing.assert_allclose(out.target[:, 0].numpy(), np.array(ref), rtol=1e-5, atol=1e-5)
    raised = (out.target - base.target)[:, 0] > 1e-9
    assert bool((out.target >= base.target - 1e-9).all())
    assert 0 < int(raised.sum()) < int((base.bootstrap != 0).sum())
    assert bool((out.floored == raised).all()) and not bool(base.floored.any())
    if floor == "follow":  # the leaders matter in these worlds: not the free road's value
        with th.no_grad():
            free = TargetBuilder(spec, GAMMA, prediction, uncertainty, h, bootstrap_floor="cruise", **kw)(
                samples, actor, critic
            )
        assert float((out.target - free.target).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="bootstrap_floor"):
        TargetBuilder(spec, GAMMA, prediction, uncertainty, h, bootstrap_floor="lattice")


@pytest.mark.parametrize("prediction", ["rp", "irp"])
def test_clipped_bootstrap_matches_reference(prediction):
    """``value_max`` / ``value_min`` clip ``Q'(o_H', .)`` from above / below: set at the quartiles of the
    batch's bootstrap values (between two of them), the batched targets equal the reference's
    ``clip(Q', value_min, value_max)`` and ``clipped`` flags exactly those outside; each bound alone clips only its side."""
    spec = WorldSpec()
    actor, critic = make_nets(spec)
    samples = make_samples(spec, 48, seed=2)
    h = 10
    with th.no_grad():
        free = TargetBuilder(spec, GAMMA, prediction, False, h, dtype=th.float64)(samples, actor, critic)
        q_h = free.bootstrap / GAMMA**h
        alive = free.bootstrap != 0
        # midway between neighbouring values near the quartiles: no value lies on a bound (rounding of q_h)
        v, j = th.sort(q_h[alive]).values, int(alive.sum()) // 4
        value_min, value_max = float(v[j] + v[j + 1]) / 2, float(v[-j - 1] + v[-j - 2]) / 2

        def clipped(**bounds):
            return TargetBuilder(spec, GAMMA, prediction, False, h, dtype=th.float64, **bounds)(samples, actor, critic)

        both = clipped(value_max=value_max, value_min=value_min)
        upper, lower = clipped(value_max=value_max), clipped(value_min=value_min)
    inf = float("inf")
    for out, lo, hi in ((both, value_min, value_max), (upper, -inf, value_max), (lower, value_min, inf)):
        ref = [reference_target(samples, i, actor, critic, spec, GAMMA, prediction, False, h, 1, hi, lo) for i in range(48)]
        np.testing.assert_allclose(out.target[:, 0].numpy(), np.array(ref), rtol=1e-5, atol=1e-5)
        assert th.equal(out.clipped, alive & ((q_h > hi) | (q_h < lo)))
        assert 0 < int(out.clipped.sum()) < int(alive.sum())
    assert int(both.clipped.sum()) > max(int(upper.clipped.sum()), int(lower.clipped.sum()))
    with pytest.raises(ValueError, match="value_max"):
        TargetBuilder(spec, GAMMA, prediction, False, h, value_max=float("nan"))
    with pytest.raises(ValueError, match="value_min"):
        TargetBuilder(spec, GAMMA, prediction, False, h, value_min=float("-inf"))
    with pytest.raises(ValueError, match="must not exceed"):
        TargetBuilder(spec, GAMMA, prediction, False, h, value_min=1.0, value_max=0.0)


@pytest.mark.parametrize("uncertainty", [False, True])
def test_irp_with_replan_period_of_the_horizon_is_rp(uncertainty):
    """``replan_steps = H'``: the plan of ``a_t`` is followed for the whole horizon, which is RP's target."""
    spec = WorldSpec(inflate_observation=uncertainty)
    actor, critic = make_nets(spec, seed=3)
    samples = make_samples(spec, 64, seed=4)
    with th.no_grad():
        rp = TargetBuilder(spec, GAMMA, "rp", uncertainty, 25, dtype=th.float64)(samples, actor, critic)
        irp = TargetBuilder(spec, GAMMA, "irp", uncertainty, 25, dtype=th.float64, replan_steps=25)(samples, actor, critic)
        irp1 = TargetBuilder(spec, GAMMA, "irp", uncertainty, 25, dtype=th.float64)(samples, actor, critic)
    np.testing.assert_allclose(irp.target.numpy(), rp.target.numpy(), rtol=1e-9, atol=1e-9)
    assert th.equal(irp.ended_collision, rp.ended_collision)
    assert float((irp1.target - rp.target).abs().max()) > 1e-3  # re-planning every step is a different target


@pytest.mark.parametrize("bad", [0, 31, 2.5, True])
def test_bad_replan_steps(bad):
    with pytest.raises(ValueError, match="replan_steps"):
        TargetBuilder(WorldSpec(), GAMMA, "irp", False, 30, replan_steps=bad)


def test_float32_targets_close_to_float64():
    """float32 world arithmetic (the training default) vs float64, same float32 networks.

    A moderate-gain actor (weights ~0.2): with the chaotic gain-0.5 actor of the reference test, float32
    rounding of the actor's matmuls alone is amplified to 1e-1 over 30 re-plans, which says nothing
    about the world model's precision. Here float32 costs ~1e-5 (s ~ 300 m rounds to 3e-5 m).
    """
    spec = WorldSpec()
    actor, critic = make_nets(spec, double=False, scale=0.2)
    samples = make_samples(spec, 128, seed=2)
    for prediction in ("rp", "irp"):
        outs = []
        for dtype in (th.float64, th.float32):
            with th.no_grad():
                outs.append(TargetBuilder(spec, GAMMA, prediction, False, 30, dtype=dtype)(samples, actor, critic))
        assert th.equal(outs[0].ended_collision, outs[1].ended_collision)
        diff = (outs[0].target - outs[1].target.double()).abs()
        assert float(diff.max()) < 5e-4, prediction


def test_min_over_several_critics():
    spec = WorldSpec()
    actor, critic2 = make_nets(spec, n_critics=2)
    samples = make_samples(spec, 32, seed=4)
    builder = TargetBuilder(spec, GAMMA, "irp", False, 5, dtype=th.float64)
    with th.no_grad():
        both = builder(samples, actor, critic2)
        singles = [builder(samples, actor, lambda o, a, q=q: (q(th.cat([o, a], 1)),)) for q in critic2.qs]
    expected = th.minimum(singles[0].target, singles[1].target)
    np.testing.assert_allclose(both.target.numpy(), expected.numpy(), rtol=1e-12)


# ---------------------------------------------------------------------------------------- UP
def test_covariances_equal_filterpy_predict():
    spec = WorldSpec()
    u = spec.uncertainty
    ego_cov, others_cov = spec.covariances()
    assert ego_cov.shape == others_cov.shape == (spec.prediction_steps + 1, 4, 4)
    for cov, pos, vel, acc_s, acc_d in (
        (ego_cov, u.ego_pos_std, u.ego_vel_std, u.ego_acc_std_s, u.ego_acc_std_d),
        (others_cov, u.others_pos_std, u.others_vel_std, u.others_acc_std_s, u.others_acc_std_d),
        (spec.static_covariances(), u.others_pos_std, u.others_vel_std, 0.0, 0.0),  # participants at rest
    ):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = transition_matrix(spec.dt)
        kf.Q = process_noise(spec.dt, acc_s, acc_d)
        kf.P = np.diag([pos**2, pos**2, vel**2, vel**2])
        np.testing.assert_allclose(cov[0], kf.P)
        for k in range(1, spec.prediction_steps + 1):
            kf.predict()
            np.testing.assert_allclose(cov[k], kf.P, rtol=1e-12, atol=1e-15)
    # the builder indexes the same covariances by step
    builder = TargetBuilder(spec, GAMMA, "irp", True, 30, dtype=th.float64)
    np.testing.assert_allclose(builder.ego_cov.numpy(), ego_cov[:31, :2, :2])
    np.testing.assert_allclose(builder.others_cov.numpy(), others_cov[:31, :2, :2])


def test_inflated_sizes_grow_with_horizon():
    spec = WorldSpec()
    ego_cov, others_cov = spec.covariances()
    for cov in (ego_cov, others_cov):
        for heading in (0.0, 0.3, -1.0):
            length, width = inflate_size(np.full(31, 4.5), np.full(31, 1.8), np.full(31, heading), cov, 2.0)
            assert np.all(np.diff(length) > 0) and np.all(np.diff(width) > 0)
            assert length[0] > 4.5 and width[0] > 1.8


def _single_sample(ego, others_now, mask, road, action, spec, reward0=0.5):
    """One-sample batch whose others keep ``others_now`` at every step (static obstacle)."""
    h1 = spec.prediction_steps + 1
    others = np.repeat(np.asarray(others_now, dtype=np.float64)[:, None, :], h1, axis=1)

    def t(x):
        return th.as_tensor(np.asarray(x, dtype=np.float64))[None]

    obs = th.zeros(1, spec.obs_dim, dtype=th.float64)
    return WorldReplayBufferSamples(
        obs,
        t(action),
        obs,
        th.zeros(1, 1, dtype=th.float64),
        th.full((1, 1), reward0, dtype=th.float64),
        None,
        t(ego),
        t(others),
        t(mask),
        t(road),
    )


def test_near_miss_is_safe_for_rp_and_a_collision_under_up():
    """Ego keeps its lane at constant speed past a parked car whose box is 0.3 m beside the ego's."""
    spec_up = WorldSpec(inflate_observation=True)
    spec = WorldSpec()
    v = 10.0
    ego = np.array([0.0, 0.0, 0.0, 0.0, v, 0.0, 0.0, 4.5, 1.8])
    # straight action: T = 3 s, d_target = 0, s_target = s + T v, s_dot_target = v
    from sb3_irp.world import action_from_goal

    road = np.array([16.7, 10.0, -6.0, 6.0, 400.0, 4.0])
    action = action_from_goal(np.array([3.0, 0.0, 3.0 * v, v]), ego, road, spec)
    assert np.all(np.abs(action) <= 1.0)
    gap = 0.3
    parked = np.zeros((spec.max_others, 7))
    parked[0] = [15.0, 1.8 / 2 + gap + 1.8 / 2, 0.0, 4.5, 1.8, 0.0, 0.0]
    mask = np.zeros(spec.max_others)
    mask[0] = 1.0
    outs = {}
    for name, s, up in (("rp", spec, False), ("rp_up", spec_up, True)):
        actor, critic = make_nets(s)
        samples = _single_sample(ego, parked, mask, road, action, s)
        with th.no_grad():
            outs[name] = TargetBuilder(s, GAMMA, "rp", up, 30, dtype=th.float64)(samples, actor, critic)
    assert not bool(outs["rp"].ended_collision[0])
    assert bool(outs["rp_up"].ended_collision[0])
    assert float(outs["rp_up"].predicted_return[0]) < float(outs["rp"].predicted_return[0]) - 3.0
    assert float(outs["rp_up"].bootstrap[0]) == 0.0


@pytest.mark.parametrize(
    "prediction,rollout_dtype,inflation",
    [("rp", "float32", "propagated"), ("irp", "float32", "propagated"), ("irp", "bfloat16", "propagated"),
     ("irp", "float32", "observed")],
)  # fmt: skip
def test_compiled_targets_equal_eager(prediction, rollout_dtype, inflation):
    """``compile=True`` (IRP's default) computes the same targets as the eager code (UP on: every piece runs)."""
    spec = WorldSpec(inflate_observation=True)
    actor, critic = make_nets(spec, double=False, scale=0.2)
    samples = make_samples(spec, 64, seed=5, dtype=th.float32)
    outs = []
    for compile_ in (False, True):
        builder = TargetBuilder(spec, GAMMA, prediction, True, 12, compile=compile_, rollout_dtype=rollout_dtype,
                                input_inflation=inflation)  # fmt: skip
        with th.no_grad():
            outs.append(builder(samples, actor, critic))
            if compile_:
                assert not any(getattr(builder, name).failed for name in builder.PIECES), "compile fell back"
    if rollout_dtype == "bfloat16":  # compiled and eager bf16 matmuls round differently
        assert float((outs[0].target - outs[1].target).abs().median()) < 0.05
        return
    _assert_outputs_close(outs[0], outs[1])
    if prediction == "irp":
        _check_guard_skipping(builder, spec, actor, critic)


def test_two_steps_per_call_equal_two_single_steps():
    """IRP's loop runs pairs of re-planning steps per (compiled) call, the odd one alone: a pair gives what
    two single steps give (the whole rollout is checked against the reference above, h = 30: 14 pairs and
    one single step)."""
    spec = WorldSpec(inflate_observation=True)
    actor, _ = make_nets(spec, double=True, scale=0.2)
    samples = make_samples(spec, 16, seed=11)
    builder = TargetBuilder(spec, GAMMA, "irp", True, 6, dtype=th.float64)
    with th.no_grad():
        others, others_in, mask, road, _, ego, _, _, obs = builder.prologue(
            samples.ego, samples.actions, samples.others, samples.mask, samples.road
        )
        covs = builder._ego_cov_steps
        pair = builder.replan_two_steps(actor, ego, obs, others_in[:, 2], others_in[:, 3], mask, road, covs[2], covs[3])
        _, ego_a, seen_a, obs_a = builder.replan_step(actor, ego, obs, others_in[:, 2], mask, road, covs[2])
        p, ego_b, seen_b, obs_b = builder.replan_step(actor, ego_a, obs_a, others_in[:, 3], mask, road, covs[3])
    assert th.equal(pair[0].lon, p.lon) and th.equal(pair[0].lat, p.lat) and th.equal(pair[0].T, p.T)
    for a, b in zip(pair[1:], (ego_b, seen_a, seen_b, obs_b), strict=True):
        assert th.equal(a, b)
    assert not th.equal(seen_a, seen_b)


def _assert_outputs_close(a_out, b_out) -> None:
    for a, b in zip(a_out, b_out, strict=True):
        if a.dtype == th.bool:
            assert th.equal(a, b)
        else:
            np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-5, atol=1e-5)


def _check_guard_skipping(builder, spec, actor, critic) -> None:
    """Repeated compiled calls skip dynamo's guards; a new batch size, or networks changed in place
    (as Polyak averaging does), must still give the eager targets."""
    eager = TargetBuilder(spec, GAMMA, "irp", True, 12, input_inflation=builder.input_inflation)
    with th.no_grad():
        for batch, seed in ((64, 7), (32, 8), (64, 9)):
            samples = make_samples(spec, batch, seed=seed, dtype=th.float32)
            _assert_outputs_close(eager(samples, actor, critic), builder(samples, actor, critic))
            for p in actor.parameters():  # in-place, like polyak_update
                p.mul_(0.9)
        assert len(builder._guards.seen) == 2  # one signature per batch size: the later calls skipped the guards
        other_actor, other_critic = copy.deepcopy(actor), copy.deepcopy(critic)  # other objects: full guards
        for p in other_actor.parameters():
            p.mul_(0.9)
        _assert_outputs_close(eager(samples, other_actor, other_critic), builder(samples, other_actor, other_critic))
        assert len(builder._guards.seen) == 1 and builder._guards.nets[0] is other_actor
        _assert_outputs_close(eager(samples, actor, critic), builder(samples, actor, critic))


def test_bf16_rollouts_close_to_float32():
    """rollout_dtype='bfloat16' (opt-in speed) changes IRP targets by rounding only; RP is unaffected."""
    spec = WorldSpec()
    actor, critic = make_nets(spec, double=False, scale=0.2)
    samples = make_samples(spec, 128, seed=6, dtype=th.float32)
    with th.no_grad():
        ref = TargetBuilder(spec, GAMMA, "irp", False, 30)(samples, actor, critic)
        bf16 = TargetBuilder(spec, GAMMA, "irp", False, 30, rollout_dtype="bfloat16")(samples, actor, critic)
        rp = TargetBuilder(spec, GAMMA, "rp", False, 30)(samples, actor, critic)
        rp16 = TargetBuilder(spec, GAMMA, "rp", False, 30, rollout_dtype="bfloat16")(samples, actor, critic)
    assert th.equal(rp.target, rp16.target)
    same_end = ref.ended_collision == bf16.ended_collision
    assert float(same_end.double().mean()) >= 0.95
    diff = (ref.target - bf16.target).abs()[same_end]
    assert float(diff.median()) < 0.05 and not th.equal(ref.target, bf16.target)
    with pytest.raises(ValueError, match="rollout_dtype"):
        TargetBuilder(spec, GAMMA, "irp", False, 30, rollout_dtype="float16")


def test_compile_falls_back_to_plain_inductor_then_eager():
    """A failing compile with COMPILE_OPTIONS retries without them; a failing plain compile runs eagerly."""
    from sb3_irp.irp.compiled import COMPILE_OPTIONS, CompiledOrEager

    def boom(*args):
        raise RuntimeError("backend failure")

    piece = CompiledOrEager("double", lambda x: x * 2)
    assert piece.options == COMPILE_OPTIONS and piece.options  # the options are used first
    piece.compiled = boom
    x = th.arange(4.0)
    with pytest.warns(UserWarning, match="compiling without"):
        th.testing.assert_close(piece(x), x * 2)
    assert piece.options is None and not piece.failed and piece.traced
    piece.compiled, piece.traced = boom, False
    with pytest.warns(UserWarning, match="running eagerly"):
        th.testing.assert_close(piece(x), x * 2)
    assert piece.failed
    th.testing.assert_close(piece(x + 1), (x + 1) * 2)  # eager from now on, no new warning
