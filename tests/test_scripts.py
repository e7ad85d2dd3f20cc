"""The scripts under scripts/ and research/ (action gap, target sweep, prediction and uncertainty errors,
checkpoint evaluation, exploration noise) on known inputs."""

from __future__ import annotations

import csv
import importlib.util
import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

gym = pytest.importorskip("gymnasium")
envs = pytest.importorskip("envs")

from exact import EXACT  # noqa: E402

from sb3_irp import IRP  # noqa: E402
from sb3_irp.world.layout import ROAD_V_DES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESEARCH = (
    "action_gap.py",
    "target_sweep.py",
    "prediction_error.py",
    "calibrate_uncertainty.py",
    "standing.py",
    "pass_feasible.py",
    "pass_value.py",
    "collisions.py",
    "timeouts.py",
    "filter_hold.py",
    "train_margin_filter.py",
)


def load_script(name: str):
    """A script of ``scripts/`` (product) or ``research/`` (the one-off investigations) as a module."""
    path = ROOT / ("research" if name in RESEARCH else "scripts") / name
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py"), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def exact_env():
    return gym.make("irp-obstacles-v0", config=EXACT)


def test_ou_noise_has_the_requested_std_and_correlation_time():
    """sb3_irp.noise's Ornstein-Uhlenbeck noise: stationary std ``std``, lag-k autocorrelation
    ``(1 - dt/tau)^k``; i.i.d. Gaussian noise has none."""
    from sb3_irp.noise import exploration_noise

    ou = exploration_noise("ou", 0.3, 1.0, 0.1)
    x = np.array([ou() for _ in range(40_000)])
    assert np.allclose(x.std(axis=0), 0.3, rtol=0.08)
    lag10 = np.corrcoef(x[:-10, 0], x[10:, 0])[0, 1]
    assert lag10 == pytest.approx(0.9**10, abs=0.06)
    normal = exploration_noise("normal", 0.3, 1.0, 0.1)
    y = np.array([normal() for _ in range(20_000)])
    assert abs(np.corrcoef(y[:-1, 0], y[1:, 0])[0, 1]) < 0.05
    with pytest.raises(ValueError, match="correlation time"):
        exploration_noise("ou", 0.3, 0.05, 0.1)
    with pytest.raises(ValueError, match="noise kind"):
        exploration_noise("pink", 0.3, 1.0, 0.1)


def test_action_gap_loads_a_zoo_goal_baseline_with_its_training_config(tmp_path):
    """``action_gap.load(path, "ddpg", ...)``: the zoo's Baseline 2 class, the same actions as the saved model,
    and the env config it was trained with (here perfect tracking) unless overridden."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.zoo.algos import register_algorithms

    module = load_script("action_gap.py")
    cls = register_algorithms()["ddpg"]
    model = cls("MlpPolicy", DummyVecEnv([exact_env]), buffer_size=100, learning_starts=10, seed=0)
    path = str(tmp_path / "ddpg_goal.zip")
    model.save(path)
    loaded, config = module.load(path, "ddpg", "irp-obstacles-v0", {"traffic_count": 0})
    assert type(loaded) is cls and config["perfect_tracking"] is True and config["traffic_count"] == 0
    obs = module.visited_states(loaded, "irp-obstacles-v0", config, 4, 0.0, 0)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    out = module.action_gap(loaded, obs, grid=5)
    assert set(out["q_range_over_action"]) == {"T", "d", "s", "v"} and out["states"] == 4


def test_action_gap_script_measures_a_known_critic():
    """research/action_gap.py on a critic replaced by ``Q(s, a) = -10 (a_d - 0.5)^2``: along ``d`` the
    range over ``[-1, 1]`` is 22.5, every other dimension is flat, and a policy at ``a_d = -1`` is
    improvable (by more than 1) on every state."""
    module = load_script("action_gap.py")

    env = exact_env()
    model = IRP("MlpPolicy", env, prediction="rp", learning_starts=10, buffer_size=100, compile_targets=False)

    class Fixed(th.nn.Module):
        def set_training_mode(self, mode: bool) -> None:
            self.train(mode)

    class KnownCritic(Fixed):
        def forward(self, obs, action):
            return (-10.0 * (action[:, 1:2] - 0.5) ** 2,)

    class FixedActor(Fixed):
        def forward(self, obs):
            return th.tensor([0.0, -1.0, 0.0, 0.5]).expand(obs.shape[0], 4)

    model.policy.critic = KnownCritic()
    model.policy.actor = FixedActor()
    obs = module.visited_states(model, "irp-obstacles-v0", EXACT, 8, 0.3, 0)
    assert obs.shape == (8, env.observation_space.shape[0])
    out = module.action_gap(model, obs, grid=21)
    assert out["q_range_over_action"]["d"] == pytest.approx(22.5, rel=1e-5)
    for name in ("T", "s", "v"):
        assert out["q_range_over_action"][name] == pytest.approx(0.0, abs=1e-6)
    assert out["frac_states_greedy_1_above_pi"]["d"] == 1.0 and out["frac_states_greedy_1_above_pi"]["T"] == 0.0
    assert out["saturated_frac"]["d"] == 1.0 and out["saturated_frac"]["T"] == 0.0
    assert out["q_pi_mean"] == pytest.approx(-22.5) and out["q_pi_std_over_states"] == pytest.approx(0.0, abs=1e-6)


def test_prediction_error_script_irp_predicts_the_exact_closed_loop(tmp_path, capsys):
    """Perfect tracking, no noise, static obstacles: IRP's predicted rewards along every horizon equal
    the rewards the env then paid (the policy re-plans every step in both), and its ego at ``H'`` is the
    env's; RP, which holds ``a_t``'s plan, is off by metres. With noise IRP is no longer exact."""
    script = load_script("prediction_error.py")
    out = script.main(["--untrained", "--episodes", "2", "--config", json.dumps(EXACT), "--json", str(tmp_path / "e.json")])
    assert out["steps"] > 50 and json.loads((tmp_path / "e.json").read_text())["steps"] == out["steps"]
    irp, rp = out["irp"], out["rp"]
    assert irp["mean_abs_error"] < 1e-4 and irp["ego_position_error_at_h_m"] < 1e-3
    assert irp["crash_agreement"] == 1.0
    assert rp["ego_position_error_at_h_m"] > 0.3 and rp["mean_abs_error"] > 100 * irp["mean_abs_error"]
    noisy = script.main(["--untrained", "--episodes", "1"])
    assert noisy["irp"]["ego_position_error_at_h_m"] > 1e-2
    with pytest.raises(SystemExit, match="not both"):
        script.main(["model.zip", "--untrained"])
    with pytest.raises(SystemExit, match="goal-action"):
        script.main(["--untrained", "--config", json.dumps({"action": "control"})])


def test_target_sweep_matches_a_per_sample_reference():
    """research/target_sweep.py with a one-step RP target and a constant target critic ``C``: along every
    action line ``y(s, a) = R_{t,dt}(a) + gamma C`` (``R`` alone where the first step ends the episode), with
    ``R`` the world model's first reward, which a per-sample numpy loop recomputes; the constant online
    critic is flat (spread 0, no correlation)."""
    from sb3_irp.world import advance, goal_from_action, plan, reward

    module = load_script("target_sweep.py")
    model = IRP("MlpPolicy", exact_env(), prediction="rp", horizon=0.1, learning_starts=10, buffer_size=100)
    model.compile_targets = False
    model._build_targets()
    with th.no_grad():
        for critic in (model.critic, model.critic_target):
            for q in critic.q_networks:
                q[-1].weight.zero_()
                q[-1].bias.fill_(3.0)
    obs, world = load_script("action_gap.py").visited_worlds(model, "irp-obstacles-v0", EXACT, 5, 0.3, 0)
    assert obs.shape[0] == 5 and world["ego"].shape == (5, 9)
    grid = 5
    out = module.target_sweep(model, obs, world, grid)
    spec, values = model.world_spec, np.linspace(-1.0, 1.0, grid)
    with th.no_grad():
        a_pi = model.actor(th.as_tensor(obs)).numpy().astype(np.float64)
    # the same states, with the target networks of a second model whose constant target critic is 7
    other = IRP("MlpPolicy", exact_env(), prediction="rp", horizon=0.1, learning_starts=10, buffer_size=100, seed=1)
    with th.no_grad():
        for q in other.critic_target.q_networks:
            q[-1].weight.zero_()
            q[-1].bias.fill_(7.0)
        a_other = other.actor(th.as_tensor(obs)).numpy().astype(np.float64)
    swapped = module.target_sweep(model, obs, world, grid, rollout_model=other)
    for result, anchor, const in ((out, a_pi, 3.0), (swapped, a_other, 7.0)):
        for j, name in enumerate(module.DIMS):
            spreads, means, r2s, best_gaps = [], [], [], []
            for i in range(5):
                ego = world["ego"][i].astype(np.float64)
                ys = []
                for v in values:
                    a = anchor[i].copy()  # the line runs through the rollout model's own action
                    a[j] = v
                    oth, mask, road = (world[k][i].astype(np.float64) for k in ("others", "mask", "road"))
                    ego1 = advance(ego, plan(ego, goal_from_action(a, ego, road, spec)), np.float64(spec.dt))
                    r, collided, offroad = reward(ego, ego1, oth[:, 1], mask, road, spec)
                    ys.append(float(r) + model.gamma * const * (1.0 - float(collided | offroad)))  # no bootstrap after an end
                ys = np.array(ys)
                spreads.append(ys.max() - ys.min())
                means.append(ys.mean())
                fit = np.polyval(np.polyfit(values, ys, 1), values)
                tot = ((ys - ys.mean()) ** 2).sum()
                r2s.append(1.0 - ((ys - fit) ** 2).sum() / tot if tot > 1e-12 else 1.0)
                best_gaps.append(abs(values[ys.argmax()] - anchor[i, j]))
            assert result[name]["target_spread"] == pytest.approx(np.mean(spreads), abs=1e-3), name
            assert result[name]["target_mean"] == pytest.approx(np.mean(means), abs=1e-3), name
            assert result[name]["target_r2_linear"] == pytest.approx(np.median(r2s), abs=2e-2), name
            assert result[name]["best_minus_anchor"] == pytest.approx(np.mean(best_gaps), abs=1e-6), name
            assert result[name]["critic_spread"] == pytest.approx(0.0, abs=1e-6) and result[name]["corr"] == 0.0
            assert result[name]["rollout_end_flips"] == 0.0  # a one-step target has no predicted ending
    assert any(out[name]["target_spread"] > 1e-3 for name in module.DIMS)  # the first reward does depend on a
    # the swapped critic's constant moves every target by gamma * (7 - 3), beyond what the anchor can
    assert swapped["T"]["target_mean"] - out["T"]["target_mean"] == pytest.approx(model.gamma * 4.0, abs=0.5)


def test_standing_goal_plane_and_its_verdicts():
    """research/standing.py: the goal plane runs through the policy's own action (its value equals the
    critic's at pi(s)), its corners are the ends of the lateral goal range; ``summarize`` sorts hand-made
    planes into the three explanations."""
    from sb3_irp.irp.targets import min_q
    from sb3_irp.world import goal_range_d

    module = load_script("standing.py")
    model = IRP("MlpPolicy", exact_env(), prediction="rp", horizon=0.5, learning_starts=10, buffer_size=100)
    model.compile_targets = False
    model._build_targets()
    obs, world = load_script("action_gap.py").visited_worlds(model, "irp-obstacles-v0", EXACT, 4, 0.3, 0)
    plane = module.goal_plane(model, obs, world, 5)
    assert plane["q"].shape == plane["y"].shape == (4, 5, 5)
    with th.no_grad():
        o = th.as_tensor(obs)
        q_pi = min_q(model.critic, o, model.actor(o)).squeeze(-1)
    np.testing.assert_allclose(plane["q_pi"].numpy(), q_pi.numpy(), rtol=1e-5, atol=1e-5)
    lo, hi = goal_range_d(th.as_tensor(world["ego"]), th.as_tensor(world["road"]), model.world_spec)
    np.testing.assert_allclose(plane["d"][:, 0, 0].numpy(), lo.numpy(), atol=1e-5)
    np.testing.assert_allclose(plane["d"][:, -1, -1].numpy(), hi.numpy(), atol=1e-5)

    # hand-made planes over d in {-4, 0, 4}: the policy at d = 0 with value 0
    d = th.tensor([-4.0, 0.0, 4.0])[None, :, None].expand(2, 3, 3)
    peak = th.zeros(2, 3, 3)
    peak[:, 0, 2] = 2.0  # the best action passes on the left, 2 above the policy
    flat = th.zeros(2, 3, 3)
    zero = th.zeros(2)
    base = {"d": d, "d_pi": zero, "q_pi": zero, "y_pi": zero}
    assert module.summarize({**base, "q": peak, "y": peak}, 0.5)["share_actor_stuck"] == 1.0
    behind = module.summarize({**base, "q": flat, "y": peak}, 0.5)
    assert behind["share_critic_behind_target"] == 1.0 and behind["share_actor_stuck"] == 0.0
    assert behind["y"]["abs_d_target_of_best_mean"] == 4.0
    assert behind["y"]["plane_range_mean"] == 2.0 and behind["q"]["plane_range_mean"] == 0.0
    assert module.summarize({**base, "q": flat, "y": flat}, 0.5)["share_target_prefers_standing"] == 1.0
    assert module.summarize({**base, "q": flat, "y": peak}, 2.5)["share_target_prefers_standing"] == 1.0  # margin


def test_standing_setting_sweep_matches_the_models_own_target_and_restores_it():
    """research/standing.py ``setting_sweep``: at the model's own re-planning period (input inflation) the
    swept target plane is the plain one; another value gives another plane; the model's setting and targets
    come back; a model the setting does not apply to is refused."""
    module = load_script("standing.py")
    model = IRP("MlpPolicy", exact_env(), prediction="irp", horizon=0.6, replan_period=0.2, learning_starts=10,
                buffer_size=100, compile_targets=False)  # fmt: skip
    obs, world = load_script("action_gap.py").visited_worlds(model, "irp-obstacles-v0", EXACT, 3, 0.3, 0)
    plain = module.summarize(module.goal_plane(model, obs, world, 3), 0.5)["y"]
    sweep = module.setting_sweep(model, obs, world, 3, "replan_period", [0.2, 0.6], 0.5)
    assert sweep["0.2"] == pytest.approx(plain)
    assert sweep["0.6"]["value_at_pi_mean"] != pytest.approx(plain["value_at_pi_mean"])
    assert model.replan_period == 0.2 and model.replan_steps == 2
    assert module.summarize(module.goal_plane(model, obs, world, 3), 0.5)["y"] == pytest.approx(plain)
    rp = IRP("MlpPolicy", exact_env(), prediction="rp", horizon=0.6, learning_starts=10, buffer_size=100)
    with pytest.raises(ValueError, match="IRP or IRP"):
        module.setting_sweep(rp, obs, world, 3, "replan_period", [0.2], 0.5)
    with pytest.raises(ValueError, match="IRP\\+UP"):
        module.setting_sweep(model, obs, world, 3, "input_inflation", ["observed"], 0.5)
    up_env = gym.make("irp-obstacles-v0", config={**EXACT, "uncertainty": True})
    up = IRP("MlpPolicy", up_env, prediction="rp", uncertainty=True, horizon=0.6, learning_starts=10, buffer_size=100,
             compile_targets=False)  # fmt: skip
    obs, world = load_script("action_gap.py").visited_worlds(up, "irp-obstacles-v0", {**EXACT, "uncertainty": True},
                                                             3, 0.3, 0)  # fmt: skip
    plain = module.summarize(module.goal_plane(up, obs, world, 3), 0.5)["y"]
    sweep = module.setting_sweep(up, obs, world, 3, "input_inflation", ["propagated", "observed"], 0.5)
    assert sweep["propagated"] == pytest.approx(plain)
    assert sweep["observed"]["value_at_pi_mean"] != pytest.approx(plain["value_at_pi_mean"])
    assert up.input_inflation == "propagated" and not up.target_builder.observed_inputs


def test_pass_feasible_census_sees_a_blocked_neighbour_lane():
    """research/pass_feasible.py: at the lattice's approach states of an exact env a pass is feasible; with
    long boxes driving beside the ego in both neighbouring lanes over the whole horizon, no passing goal is
    (and a staying one still is); inflating with a huge ``k_sigma`` makes every goal collide."""
    from sb3_irp.policies.lattice import LatticePolicy
    from sb3_irp.world.layout import (
        EGO_S,
        EGO_S_DOT,
        OTH_D,
        OTH_LENGTH,
        OTH_S,
        OTH_V_S,
        OTH_WIDTH,
        ROAD_D_MAX,
        ROAD_D_MIN,
        ROAD_LANE_WIDTH,
    )

    module = load_script("pass_feasible.py")
    env = exact_env()
    states, successes = module.approach_states(env, LatticePolicy(), 1, 0, 30.0)
    assert states and all(np.any(module.ahead_mask(w, 30.0)) for w in states)
    speed, gap = module.state_speed_gap(states[0])
    assert 0.0 < gap < 30.0 and speed == pytest.approx(float(states[0]["ego"][EGO_S_DOT]))
    spec = env.unwrapped.world_spec
    checker = LatticePolicy(margin_s=0.0, margin_d=0.0, headway=0.0)
    short = LatticePolicy(margin_s=0.0, margin_d=0.0, headway=0.0, tail=False)
    free = module.census(states[:3], spec, checker, short)
    assert free["pass_feasible"] == 1.0 and free["states_with_both"] >= 1
    assert states[0]["action"].shape == (4,) and free["own_collides"] == 0.0  # the lattice's own plans are free

    blocked = []
    for w in states[:3]:
        w = {k: np.array(v, copy=True) for k, v in w.items()}
        ego, others, mask, road = w["ego"], w["others"], w["mask"], w["road"]
        half_lane, t = 0.5 * float(road[ROAD_LANE_WIDTH]), spec.dt * np.arange(others.shape[1])
        free_slots = np.flatnonzero(mask == 0)
        assert free_slots.size >= 2
        # two free slots become 200-m boxes driving beside the ego that cover the road from 0.5 m beyond the
        # target lane's edges (d = 0 at its centre): every goal half a lane or more from it runs into one
        edge = half_lane + 0.5
        for k, (lo, hi) in zip(free_slots[:2], ((edge, road[ROAD_D_MAX] + 5.0), (road[ROAD_D_MIN] - 5.0, -edge))):
            others[k] = 0.0
            others[k, :, OTH_S] = ego[EGO_S] + ego[EGO_S_DOT] * t
            others[k, :, OTH_D], others[k, :, OTH_WIDTH] = 0.5 * (lo + hi), hi - lo
            others[k, :, OTH_LENGTH], others[k, :, OTH_V_S] = 200.0, ego[EGO_S_DOT]
            mask[k] = 1
        blocked.append(w)
    out = module.census(blocked, spec, checker, short)
    assert out["pass_feasible"] == 0.0 and out["stay_feasible"] > 0.0
    assert np.isnan(out["pass_minus_stay_horizon"]) and out["states_with_both"] == 0

    huge = gym.make("irp-obstacles-v0", config={**EXACT, "uncertainty": True, "k_sigma": 1e3}).unwrapped.world_spec
    none = module.census(states[:3], huge, checker, short)
    assert none["pass_feasible"] == 0.0 and none["stay_feasible"] == 0.0
    assert none["own_collides"] == 1.0


def test_collisions_classifies_the_overlapping_partners_by_their_state_a_step_earlier():
    """research/collisions.py: only participants whose box overlaps the ego's at the crash are rows; each is
    described by where it was at the decision before (ahead / behind in the ego's half lane, else side), by its
    speed there (parked below the threshold) and by the ego's lateral speed then."""
    from envs.vehicles import LANE_WIDTH
    from sb3_irp.world.layout import (
        EGO_D_DOT,
        EGO_DIM,
        EGO_LENGTH,
        EGO_S,
        EGO_S_DOT,
        EGO_WIDTH,
        OTH_D,
        OTH_LENGTH,
        OTH_S,
        OTH_V_S,
        OTH_WIDTH,
    )

    module = load_script("collisions.py")
    ego = np.zeros(EGO_DIM)
    ego[EGO_LENGTH], ego[EGO_WIDTH], ego[EGO_S_DOT] = 5.0, 2.0, 3.0

    def other(s, d, v):
        row = np.zeros(7)
        row[OTH_S], row[OTH_D], row[OTH_LENGTH], row[OTH_WIDTH], row[OTH_V_S] = s, d, 5.0, 2.0, v
        return row

    ego0 = ego.copy()
    ego0[EGO_S], ego0[EGO_D_DOT] = -1.0, 0.5
    before = np.stack([other(5.0, 0.5, 0.0), other(-2.0, LANE_WIDTH, 6.0), other(50.0, 0.0, 0.0), other(-6.0, 0.0, 8.0)])
    after = np.stack([other(4.5, 0.5, 0.0), other(-1.0, 1.5, 6.0), other(50.0, 0.0, 0.0), other(-9.0, 0.0, 8.0)])
    rows = module.classify((ego0, before), (ego, after), parked_speed=0.5, lateral_speed=0.3)
    assert [(r["partner"], r["where"]) for r in rows] == [("parked", "ahead"), ("moving", "side")]
    assert all(r["ego_changing_lane"] for r in rows)
    assert rows[0]["ds"] == pytest.approx(6.0) and rows[1]["dd"] == pytest.approx(LANE_WIDTH)
    # the car behind, moved onto the ego, is a rear-end from behind; a slow ego lateral speed is no lane change
    after[3, OTH_S] = -2.0
    ego0[EGO_D_DOT] = 0.1
    rows = module.classify((ego0, before), (ego, after), parked_speed=0.5, lateral_speed=0.3)
    assert [(r["partner"], r["where"]) for r in rows] == [("parked", "ahead"), ("moving", "side"), ("moving", "behind")]
    assert not any(r["ego_changing_lane"] for r in rows)
    assert module.classify((ego0, before[:0]), (ego, after[:0]), 0.5, 0.3) == []


def test_collisions_check_knew_a_box_on_the_ego_and_a_free_road():
    """research/collisions.py ``what_the_check_knew``: on an empty road (every slot absent) the policy's
    plan is free over the whole horizon and a free candidate exists; with one slot a 400-m box over the
    whole road around the ego at every step, the plan collides in its first step and no candidate is free."""
    from sb3_irp.policies.lattice import LatticePolicy
    from sb3_irp.world.layout import EGO_S, OTH_D, OTH_LENGTH, OTH_S, OTH_WIDTH

    module = load_script("collisions.py")
    env = exact_env()
    _, info = env.reset(seed=3)
    spec, scorer = env.unwrapped.world_spec, LatticePolicy()
    world = {k: np.array(v, copy=True) for k, v in info["world"].items()}
    world["mask"][:] = 0
    action = np.zeros(4, dtype=np.float32)
    free = module.what_the_check_knew(world, action, spec, scorer)
    assert free == {"check_first_end": world["others"].shape[1] - 1, "escape_feasible": True}
    world["others"][0] = 0.0
    world["others"][0, :, OTH_S] = world["ego"][EGO_S]
    world["others"][0, :, OTH_D], world["others"][0, :, OTH_LENGTH], world["others"][0, :, OTH_WIDTH] = 0.0, 400.0, 40.0
    world["mask"][0] = 1
    blocked = module.what_the_check_knew(world, action, spec, scorer)
    assert blocked == {"check_first_end": 0, "escape_feasible": False}


def test_collisions_goal_values_hold_the_goal_like_rp():
    """research/collisions.py ``goal_values``: ``q`` and ``y`` are the model's critic and target at the given
    goals; an IRP model's ``y_held`` is the target of an RP model with the same networks (the goal held over
    the horizon), and the IRP model's re-planning period is restored; an RP model has no ``y_held``."""
    from sb3_irp.irp.targets import min_q

    module = load_script("collisions.py")
    kwargs = dict(horizon=0.6, learning_starts=10, buffer_size=100, compile_targets=False, seed=0)
    irp = IRP("MlpPolicy", exact_env(), prediction="irp", replan_period=0.2, **kwargs)
    rp = IRP("MlpPolicy", exact_env(), prediction="rp", **kwargs)
    rp.policy.load_state_dict(irp.policy.state_dict())
    obs, world = load_script("action_gap.py").visited_worlds(irp, "irp-obstacles-v0", EXACT, 2, 0.3, 0)
    actions = np.array([[0.0, 0.0, 0.0, 0.0], [0.5, -0.8, 0.2, 0.9]], dtype=np.float32)
    state = {k: v[0] for k, v in world.items()}
    out = module.goal_values(irp, obs[0], state, actions)
    held = module.goal_values(rp, obs[0], state, actions)
    assert "y_held" not in held and out["y_held"] == pytest.approx(held["y"], abs=1e-5)
    assert out["y"] != pytest.approx(out["y_held"], abs=1e-5)
    assert irp.replan_period == 0.2 and irp.replan_steps == 2
    assert module.goal_values(irp, obs[0], state, actions)["y"] == pytest.approx(out["y"])
    q = min_q(irp.critic, th.as_tensor(np.repeat(obs[:1], 2, axis=0)), th.as_tensor(actions))
    assert out["q"] == pytest.approx(q.squeeze(-1).tolist(), abs=1e-5)


def test_pass_value_steady_rewards_and_break_even():
    """research/pass_value.py: the steady-state reward is ``no_collision exp(P / no_collision)`` with
    ``P = w_d |d| + w_v |v - v_des|`` (no acceleration), and a pass that stays one lane over for the
    break-even time is worth, summed step by step, what following forever is worth."""
    module = load_script("pass_value.py")
    spec, road = module.scenario_world("irp-traffic-v0", {"policy_frequency": 5})
    w, v_des = spec.reward, float(road[ROAD_V_DES])
    for v, d in [(13.0, 0.0), (5.0, 0.0), (v_des, 4.0), (9.0, -1.5)]:
        expected = w.no_collision * np.exp((w.d * abs(d) + w.v * abs(v - v_des)) / w.no_collision)
        assert module.steady_reward(spec, road, v, d) == pytest.approx(expected, rel=1e-9)
    follow, over, own, gamma, hz = 0.256, 0.225, 0.5, 0.98, 5
    seconds = module.break_even_seconds(follow, over, own, gamma, hz)
    n = seconds * hz
    steps = np.arange(20000)
    pass_value = np.sum(np.where(steps < n, over, own) * gamma**steps)  # n is not an integer: close to, not at
    assert pass_value == pytest.approx(follow / (1 - gamma), abs=own - over)
    below, above = int(np.floor(n)), int(np.ceil(n))
    value = [np.sum(np.where(steps < k, over, own) * gamma**steps) for k in (below, above)]
    assert value[0] >= follow / (1 - gamma) >= value[1]
    assert module.break_even_seconds(0.2, 0.225, 0.5, gamma, hz) == float("inf")
    assert module.break_even_seconds(0.6, 0.225, 0.5, gamma, hz) == 0.0


def test_target_sweep_line_statistics():
    """``line_stats`` on hand-made lines: an affine line has R^2 = 1 and its best value at a bound, a
    parabola peaking at the anchor has R^2 ~ 0 and its best at the anchor; flips count lines whose
    predicted ending changes; the correlation of ``y`` with ``-y`` is -1."""
    module = load_script("target_sweep.py")
    values = th.linspace(-1.0, 1.0, 5)
    y = th.stack([2.0 * values + 1.0, -(values**2), -(values - 0.5).abs()])  # affine, parabola, kink at 0.5
    ends = th.tensor([[False] * 5, [False, False, True, True, True], [True] * 5])
    anchor = th.tensor([0.0, 0.0, 0.5])
    stats = module.line_stats(y, -y, ends, values, anchor)
    r2_parabola = 0.0  # symmetric about 0: the fitted slope is 0
    x, k = values.numpy(), -np.abs(values.numpy() - 0.5)
    fit = np.polyval(np.polyfit(x, k, 1), x)
    r2_kink = 1.0 - ((k - fit) ** 2).sum() / ((k - k.mean()) ** 2).sum()
    assert stats["target_r2_linear"] == pytest.approx(np.median([1.0, r2_parabola, r2_kink]), abs=1e-6)
    assert stats["target_best_at_bound"] == pytest.approx(1 / 3)  # only the affine line
    assert stats["critic_best_at_bound"] == 1.0  # -y: the affine line at -1, the parabola and the kink at the ends
    assert stats["rollout_end_flips"] == pytest.approx(1 / 3)
    assert stats["best_minus_anchor"] == pytest.approx((1.0 + 0.0 + 0.0) / 3)
    assert stats["corr"] == pytest.approx(-1.0)
    assert stats["target_spread"] == pytest.approx((4.0 + 1.0 + 1.5) / 3)


def test_calibrate_uncertainty_measures_the_others_prediction_errors(tmp_path):
    """research/calibrate_uncertainty.py. Static obstacles seen without detection noise are predicted
    exactly: every error is 0 (float32) and every box covers it. With detection noise only, an obstacle's error at
    step ``k`` is ``-(n_pos + k dt n_vel)``: its RMS follows the model's initial covariance propagated
    without process noise, and the fitted acceleration std is below the model's. The least-squares fit recovers an
    acceleration std from errors generated by the model itself; the neighbouring-lane step is the first
    at which the inflated half-widths reach the lane width."""
    from sb3_irp.world.layout import WorldSpec, process_noise, transition_matrix
    from sb3_irp.world.uncertainty import propagate_covariance

    module = load_script("calibrate_uncertainty.py")
    exact = module.main(["--untrained", "--episodes", "2", "--config", json.dumps(EXACT), "--json", str(tmp_path / "c.json")])
    assert exact["matched_slots"] > 20 and exact["unmatched_slots"] == 0
    rows = [r for r in exact["steps"] if r["n"]]
    assert len(rows) == 30 and json.loads((tmp_path / "c.json").read_text())["matched_slots"] == exact["matched_slots"]
    # (the world stores float32: errors of ~1e-5 m)
    assert all(r["rms_s"] < 1e-4 and r["rms_d"] < 1e-4 and r["covered_1sigma"] == 1.0 for r in rows)
    assert max(exact["fitted_others_acc_std"]) < 1e-3
    module.main(["--plot", str(tmp_path / "c.json"), "-o", str(tmp_path / "c.png")])
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"

    noisy = module.main(["--untrained", "--episodes", "3"])
    spec = WorldSpec()
    f = transition_matrix(spec.dt)
    no_process = propagate_covariance(spec.covariances()[1][0], f, np.zeros((4, 4)), 30)
    for r in noisy["steps"]:
        if r["k"] in (1, 30):
            assert r["rms_s"] == pytest.approx(np.sqrt(no_process[r["k"], 0, 0]), rel=0.25)
    # static obstacles need less process noise than the model's 0.5 m/s^2 (~0.1-0.3 from 3-20 episodes)
    assert noisy["fitted_others_acc_std"][0] < 0.45

    # the fit recovers the acceleration std of errors made by the model (0.2 m initial position std kept)
    a_s, a_d = 1.3, 0.4
    var = propagate_covariance(spec.covariances()[1][0], f, process_noise(spec.dt, a_s, a_d), 30)
    mse = np.stack([var[:, 0, 0], var[:, 1, 1]], axis=-1)
    assert module.fitted_acceleration_stds(spec, mse, np.full(31, 100)) == pytest.approx((a_s, a_d), rel=1e-9)

    for k_sigma in (1.0, 2.0, 3.0):
        k = module.adjacent_lane_overlap_step(spec, 4.0, 2.0, 2.0, k_sigma)
        ego_cov, others_cov = spec.covariances()
        reach = [2.0 + k_sigma * (np.sqrt(ego_cov[i][1, 1]) + np.sqrt(others_cov[i][1, 1])) for i in range(31)]
        if k is None:
            assert max(reach) < 4.0
        else:
            assert reach[k] >= 4.0 and (k == 0 or reach[k - 1] < 4.0)
    overlap = {k: module.adjacent_lane_overlap_step(spec, 4.0, 2.0, 2.0, k) for k in (1.0, 2.0, 3.0)}
    assert overlap[1.0] is None and overlap[3.0] < overlap[2.0] <= 30  # 1 sigma leaves room in the lane
    with pytest.raises(SystemExit, match="not both"):
        module.main(["model.zip", "--untrained"])


def test_eval_checkpoints_matches_evaluate_and_resumes(tmp_path, capsys):
    """``eval_checkpoints.py``: each selected checkpoint's rates equal ``sb3_irp.evaluate`` on the same seeds, the
    interval holds the rate, a second call with one more budget evaluates only that one, bad input is refused."""
    from sb3_irp import train
    from sb3_irp.evaluate import evaluate

    folder = tmp_path / "logs"
    train.main(
        ["--algo", "ddpg", "--env", "irp-obstacles-v0", "--seed", "0", "-f", str(folder), "-n", "90",
         "--save-freq", "30", "-params", "learning_starts:40", "batch_size:8", "buffer_size:200"]
    )  # fmt: skip
    run = folder / "ddpg" / "irp-obstacles-v0_1"
    module = load_script("eval_checkpoints.py")
    assert sorted(module.checkpoints(run)) == [30, 60, 90]
    out = tmp_path / "ckpt.json"
    common = ["-n", "2", "--seed", "7", "-o", str(out), "--no-progress"]
    assert module.main([f"mine={run}", "--steps", "30", "90", *common, "--plot", str(tmp_path / "c.png")]) == 0
    data = json.loads(out.read_text())
    assert sorted(data["runs"]["mine"], key=int) == ["30", "90"] and (tmp_path / "c.png").stat().st_size > 0
    for steps in ("30", "90"):
        ref = evaluate(["--model", str(run / f"rl_model_{steps}_steps.zip"), "-n", "2", "--seed", "7", "-o",
                        str(tmp_path / f"ref{steps}.json"), "--no-progress"])  # fmt: skip
        entry = data["runs"]["mine"][steps]
        for rate in module.RATES:
            assert entry[rate] == pytest.approx(ref[rate])
            lo, hi = entry[rate.replace("_rate", "_ci")]
            assert lo <= entry[rate] <= hi
    # resume: the two entries are kept (not re-evaluated), the new budget is added
    calls = []
    original = module.evaluate_checkpoint
    module.evaluate_checkpoint = lambda path, n, seed: calls.append(path) or original(path, n, seed)
    assert module.main([f"mine={run}", "--every", "30", *common]) == 0
    assert [p.name for p in calls] == ["rl_model_60_steps.zip"]
    assert sorted(json.loads(out.read_text())["runs"]["mine"], key=int) == ["30", "60", "90"]
    # a call with fewer budgets keeps the others; other episodes or another seed start afresh
    assert module.main([f"mine={run}", "--steps", "60", *common]) == 0
    assert len(calls) == 1 and sorted(json.loads(out.read_text())["runs"]["mine"], key=int) == ["30", "60", "90"]
    assert module.main([f"mine={run}", "--steps", "60", "-n", "1", "--seed", "7", "-o", str(out), "--no-progress"]) == 0
    assert len(calls) == 2 and sorted(json.loads(out.read_text())["runs"]["mine"]) == ["60"]
    # another run added later: the earlier run stays
    assert module.main([f"other={run}", "--steps", "30", "-n", "1", "--seed", "7", "-o", str(out), "--no-progress"]) == 0
    assert sorted(json.loads(out.read_text())["runs"]) == ["mine", "other"]
    assert "mine" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no checkpoint at"):
        module.main([str(run), "--steps", "45", *common])
    with pytest.raises(SystemExit, match="no rl_model"):
        module.main([str(tmp_path), "--every", "30", *common])
    with pytest.raises(SystemExit, match="labelled"):
        module.main([f"a={run}", f"a={run}", "--every", "30", *common])


def test_wilson_interval():
    module = load_script("eval_checkpoints.py")
    lo, hi = module.wilson(0, 50)
    assert lo == 0.0 and 0.05 < hi < 0.09  # the rule of three's neighbourhood: 3/50 = 0.06
    lo, hi = module.wilson(25, 50)
    assert lo == pytest.approx(0.366, abs=2e-3) and hi == pytest.approx(0.634, abs=2e-3)


def test_benchmark_table_collects_the_cells(tmp_path):
    """Every ``<policy>_<env>.json`` of the folder becomes a row of its scenario's table and of the CSV, with
    the rates in % and their intervals; a folder without cells or a broken JSON is a one-line error."""
    module = load_script("benchmark_table.py")
    rates = {"success_rate": 0.25, "collision_rate": 0.5, "offroad_rate": 0.0, "timeout_rate": 0.25}
    cis = {k.replace("_rate", "_ci"): [v / 2, min(1.0, v * 2 + 0.01)] for k, v in rates.items()}
    base = dict(episodes=4, seeds=[10000, 10001, 10002, 10003], avg_reward_per_step=0.125, off_lane_at_goal_rate=0.0)
    base["off_lane_at_goal_ci"] = [0.0, 0.5]
    (tmp_path / "zero_irp-traffic-v0.json").write_text(json.dumps({**base, **rates, **cis}))
    lattice = {**base, **rates, **cis, "success_rate": 1.0, "collision_rate": 0.0}
    lattice.update(success_ci=[0.5, 1.0], collision_ci=[0.0, 0.01])
    (tmp_path / "lattice_irp-traffic-v0.json").write_text(json.dumps(lattice))
    assert module.main([str(tmp_path)]) == 0
    table = (tmp_path / "table.md").read_text()
    assert "`irp-traffic-v0` (4 episodes" in table and "irp-obstacles-v0" not in table
    assert "| `zero` | 25.0 [12, 51] | 50.0 [25, 100] |" in table and "| `lattice` | 100.0 [50, 100] | 0.0 [0, 1] |" in table
    rows = list(csv.DictReader(io.StringIO((tmp_path / "table.csv").read_text())))
    assert [(r["policy"], r["success_rate"]) for r in rows] == [("lattice", "1.0000"), ("zero", "0.2500")]
    assert (tmp_path / "benchmark.png").stat().st_size > 1000
    (tmp_path / "random_irp-traffic-v0.json").write_text("{broken")
    with pytest.raises(SystemExit, match="random_irp-traffic-v0.json is not valid JSON"):
        module.main([str(tmp_path)])
    assert module.main([str(tmp_path / "nothing")]) == 2


def test_timeouts_names_a_slow_leader_the_target_lane_and_the_lattices_pass():
    """research/timeouts.py on hand-built worlds (lanes at -4, 0 (target), 4 m; desired speed 13.89 m/s): a car
    at 4 m/s 15 m ahead in the ego's lane is a slow leader that the lattice passes in the free lane beside it;
    the same car at the desired speed is not slow and the lattice keeps the lane; a car beside the ego or
    beyond the gap is no leader; an ego in the neighbour lane is off the target lane."""
    from test_policies import ROAD3, SPEC, ego_state, make_world

    from sb3_irp.policies.lattice import LatticePolicy

    module = load_script("timeouts.py")
    lattice = LatticePolicy()
    slow = make_world(ego_state(0.0, 0.0, 8.0), [(15.0, 0.0, 4.0)], ROAD3)
    assert module.decision_facts(slow, 30.0, 0.8) == {"behind_slow_leader": True, "in_target_lane": True}
    assert module.lattice_changes_lane(slow, SPEC, lattice)
    steady = make_world(ego_state(0.0, 0.0, 13.89), [(25.0, 0.0, 13.89)], ROAD3)
    assert module.decision_facts(steady, 30.0, 0.8) == {"behind_slow_leader": False, "in_target_lane": True}
    assert not module.lattice_changes_lane(steady, SPEC, lattice)
    for cars in ([(15.0, 4.0, 4.0)], [(45.0, 0.0, 4.0)], [(-10.0, 0.0, 4.0)]):
        assert module.leader(make_world(ego_state(), cars, ROAD3), 30.0) is None
    beside = make_world(ego_state(0.0, 4.0), [], ROAD3)
    assert module.decision_facts(beside, 30.0, 0.8) == {"behind_slow_leader": False, "in_target_lane": False}
    facts = [{"behind_slow_leader": b, "in_target_lane": t} for b, t in ((True, True), (True, False), (False, False))]
    assert module.classify(facts) == "slow leader"
    assert module.classify(facts[1:] + facts[2:]) == "off the target lane"
    assert module.classify([{"behind_slow_leader": False, "in_target_lane": True}] * 2 + facts[1:2]) == "slow on a free lane"


def test_holding_filter_offers_the_continuation_of_its_replacement_until_a_proposal_passes():
    """research/filter_hold.py: after replacing an unsafe goal, the filter's next replacement may continue that
    plan (with its candidate grid removed, the continuation is what it executes instead of the unsafe proposal);
    a proposal that passes the check is executed unchanged and the held plan is forgotten."""
    from envs.safety import SafetyFilter

    module = load_script("filter_hold.py")
    env = exact_env()
    _, info = env.reset(seed=3)
    spec, zero = env.unwrapped.world_spec, np.zeros(4, dtype=np.float32)
    for _ in range(100):  # the constant zero goal drives into the first obstacle: find where the check says so
        if SafetyFilter().unsafe(info["world"], spec, zero[None])[0]:
            break
        _, _, terminated, truncated, info = env.step(zero)
        assert not (terminated or truncated)
    world = info["world"]
    filt = module.HoldingFilter()
    first, filtered = filt(world, spec, zero)
    assert filtered and not np.allclose(first, zero) and filt.lattice._goal is not None
    keep = filt.lattice.continuation(world, spec)
    assert keep is not None and not filt.unsafe(world, spec, keep[None])[0]
    grid = filt.lattice.candidates
    filt.lattice.candidates = lambda w, s: np.zeros((0, 4), dtype=np.float32)
    second, filtered = filt(world, spec, zero)
    assert filtered and np.allclose(second, keep)
    filt.lattice.candidates = grid
    passed, filtered = filt(world, spec, first)
    assert not filtered and np.array_equal(passed, first) and filt.lattice._goal is None


def test_lookahead_filter_rejects_a_plan_that_leaves_no_free_goal_a_decision_later():
    """research/filter_hold.py's lookahead filter: ``next_world`` shifts the predictions by one step and extends
    them at constant velocity; a plan into a wall of parked cars 16 m ahead is a dead end a decision later
    (so is braking: the grid has no 1.4-s stop), 18 m ahead braking is not; a safe proposal that is a dead end
    is replaced by a candidate that is none; the margin filter rejects a plan the own boxes let pass."""
    from test_policies import ROAD3, SPEC, ego_state, make_world
    from test_safety import keep_lane

    from envs.safety import SafetyFilter
    from sb3_irp.policies import action_of
    from sb3_irp.world.layout import OTH_S

    module = load_script("filter_hold.py")
    wall = lambda x: make_world(ego_state(), [(x, -4.0, 0.0), (x, 0.0, 0.0), (x, 4.0, 0.0)], ROAD3)  # noqa: E731
    moving = make_world(ego_state(), [(30.0, 0.0, 5.0)], ROAD3)
    ahead = module.next_world(moving, ego_state(s=1.4), SPEC)
    assert ahead["others"].shape == moving["others"].shape and ahead["ego"][0] == np.float32(1.4)
    np.testing.assert_allclose(ahead["others"][0, :-1], moving["others"][0, 1:])
    assert ahead["others"][0, -1, OTH_S] == pytest.approx(moving["others"][0, -1, OTH_S] + 5.0 * SPEC.dt)

    filt = module.LookaheadFilter()
    brake = lambda w: action_of(np.array([[1.5, 0.0, 0.75 * 13.89, 0.0]], dtype=np.float32), w, SPEC)[0]  # noqa: E731
    assert filt.dead_end(wall(16.0), SPEC, keep_lane(wall(16.0), 13.89)) and filt.dead_end(wall(16.0), SPEC, brake(wall(16.0)))
    assert (
        not filt.dead_end(wall(18.0), SPEC, brake(wall(18.0)))
        and not filt.unsafe(wall(18.0), SPEC, brake(wall(18.0))[None])[0]
    )

    free = make_world(ego_state(), [], ROAD3)
    a = keep_lane(free, 13.89)
    assert filt(free, SPEC, a) == (pytest.approx(a), False)  # neither unsafe nor a dead end: executed unchanged
    calls: list[np.ndarray] = []
    filt.dead_end = lambda w, s, x: (calls.append(np.asarray(x)), len(calls) <= 2)[1]  # the proposal and the first pick
    chosen, replaced = filt(free, SPEC, a)
    first, _ = SafetyFilter().lattice.decide(free, SPEC, np.concatenate([filt.lattice.candidates(free, SPEC), a[None]]))
    assert replaced and len(calls) == 3 and np.allclose(calls[1], first) and not np.allclose(chosen, first)

    near = make_world(ego_state(), [(3.0, 2.3, 13.89)], ROAD3)  # beside at 2.3 m: 2-m wide boxes clear, margins not
    b = keep_lane(near, 13.89)
    assert not SafetyFilter().unsafe(near, SPEC, b[None])[0] and module.MarginFilter().unsafe(near, SPEC, b[None])[0]


def test_train_margin_filter_trains_with_the_margin_check_in_the_env_filter(monkeypatch):
    """research/train_margin_filter.py: inside the training call, the env's SafetyFilter rejects a plan that keeps
    clear of the boxes but not of the lattice's margins, and the training gets the script's arguments."""
    from test_policies import ROAD3, SPEC, ego_state, make_world
    from test_safety import keep_lane

    import envs.safety
    from sb3_irp import train

    monkeypatch.setattr(envs.safety.SafetyFilter, "margins", False)  # restored after
    near = make_world(ego_state(), [(3.0, 2.3, 13.89)], ROAD3)
    b = keep_lane(near, 13.89)
    assert not envs.safety.SafetyFilter().unsafe(near, SPEC, b[None])[0]
    seen = {}

    def fake_main(argv):
        seen["argv"] = list(argv)
        seen["unsafe"] = bool(envs.safety.SafetyFilter().unsafe(near, SPEC, b[None])[0])

    monkeypatch.setattr(train, "main", fake_main)
    load_script("train_margin_filter.py").main(["--algo", "irp", "-n", "10"])
    assert seen == {"argv": ["--algo", "irp", "-n", "10"], "unsafe": True}
