"""The rendered frame: the paper's Fig. RP live (predicted boxes, Minkowski outlines under UP, status line)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.rendering import INFLATED_PLAN_COLOR, INFLATED_PREDICTION_COLOR, PREDICTION_COLOR, TEXT_COLOR, box_corners
from sb3_irp.world import layout as L

STRAIGHT = np.array([0.5, 0.0, 0.0, 0.5])  # a goal in the target lane at a moderate speed


def _env(uncertainty: bool, seed: int = 20001, steps: int = 8):
    env = gym.make("irp-overtake-v0", render_mode="rgb_array", config={"uncertainty": uncertainty}).unwrapped
    env.reset(seed=seed)
    for _ in range(steps):
        env.step(STRAIGHT)
    return env


def _count(frame: np.ndarray, color) -> int:
    return int(np.all(frame == np.array(color, dtype=np.uint8), axis=-1).sum())


@pytest.fixture(scope="module")
def frames():
    on, off = _env(True), _env(False)
    out = {"on": (on, on.render()), "off": (off, off.render())}
    yield out
    on.close()
    off.close()


def test_inflated_outlines_drawn_only_under_uncertainty(frames):
    (on, f_on), (off, f_off) = frames["on"], frames["off"]
    o_on, o_off = on.overlay_points(), off.overlay_points()
    assert o_off["others_inflated"] is None and o_off["ego_inflated"] is None
    assert o_on["others_boxes"].shape[0] >= 1 and o_on["others_inflated"].shape == o_on["others_boxes"].shape
    # the same scene (uncertainty changes the observation only): the same predicted boxes
    np.testing.assert_allclose(o_on["others_boxes"], o_off["others_boxes"])
    assert _count(f_on, INFLATED_PREDICTION_COLOR) > 50 and _count(f_on, INFLATED_PLAN_COLOR) > 50
    assert _count(f_off, INFLATED_PREDICTION_COLOR) == 0 and _count(f_off, INFLATED_PLAN_COLOR) == 0
    assert _count(f_off, PREDICTION_COLOR) > 50  # the predicted boxes themselves are drawn either way
    assert not np.array_equal(f_on, f_off)


def test_inflated_boxes_are_the_minkowski_bound_and_grow(frames):
    """Inflated size = the box's size + 2 k sqrt(u^T P u) (a slow per-box reference), growing with the step."""
    env = frames["on"][0]
    o = env.overlay_points()
    spec = env.world_spec
    ego_cov, others_cov = spec.covariances()
    k = spec.uncertainty.k_sigma
    for boxes, inflated, covs in (
        (o["others_boxes"], o["others_inflated"], others_cov),
        (o["ego_boxes"], o["ego_inflated"], ego_cov),
    ):
        boxes, inflated = boxes.reshape(-1, len(o["steps"]), 5), inflated.reshape(-1, len(o["steps"]), 5)
        np.testing.assert_allclose(inflated[..., :3], boxes[..., :3])  # same centre and heading
        for j, step in enumerate(o["steps"]):
            p = covs[step][:2, :2]
            for b, bi in zip(boxes[:, j], inflated[:, j]):
                u = np.array([math.cos(b[2]), math.sin(b[2])])
                n = np.array([-u[1], u[0]])
                assert bi[3] == pytest.approx(b[3] + 2 * k * math.sqrt(u @ p @ u), rel=1e-5)
                assert bi[4] == pytest.approx(b[4] + 2 * k * math.sqrt(n @ p @ n), rel=1e-5)
        growth = inflated[..., 3] - boxes[..., 3]
        assert np.all(np.diff(growth, axis=-1) > 0), growth  # the outline grows along the horizon


def test_frame_is_not_blank_and_the_road_fills_it(frames):
    env, frame = frames["on"]
    h, w = env.config["screen_height"], env.config["screen_width"]
    assert frame.shape == (h, w, 3) and frame.dtype == np.uint8
    assert frame.std() > 10
    surface = env.viewer.sim_surface
    y_lo, y_hi = env.road.edges_y()
    top, bottom = surface.pos2pix(0.0, y_lo)[1], surface.pos2pix(0.0, y_hi)[1]
    assert 0 < top < bottom < h and (bottom - top) >= 0.6 * h
    # the view follows the ego: its pixel column is the same after more steps
    x0 = surface.pos2pix(*env.vehicle.position)[0]
    for _ in range(5):
        env.step(STRAIGHT)
    env.render()
    assert abs(surface.pos2pix(*env.vehicle.position)[0] - x0) <= 1
    assert abs(x0 - env.config["centering_position"][0] * w) <= 1


def test_status_line_is_drawn_and_names_the_outcome():
    env = gym.make("irp-overtake-v0", render_mode="rgb_array").unwrapped
    env.reset(seed=20002)
    frame = env.render()
    top = frame[:30]
    assert _count(top, TEXT_COLOR) > 50  # the text band above the road
    assert _count(frame[40:], TEXT_COLOR) < _count(top, TEXT_COLOR)
    assert "t  0.0 s" in env.overlay_points()["text"]
    done = False
    while not done:
        _, r, term, trunc, info = env.step(STRAIGHT)
        done = term or trunc
    text = env.overlay_points()["text"]
    assert f"r {r:+.2f}" in text and f"outcome: {info['outcome']}" in text, text
    env.close()


def test_rendering_does_not_change_the_episode():
    """Rendering every step leaves observations and rewards bit-identical."""
    a = gym.make("irp-traffic-v0", render_mode="rgb_array", config={"uncertainty": True}).unwrapped
    b = gym.make("irp-traffic-v0", config={"uncertainty": True}).unwrapped
    oa, _ = a.reset(seed=20003)
    ob, _ = b.reset(seed=20003)
    for _ in range(6):
        a.render()
        oa, ra, *_ = a.step(STRAIGHT)
        ob, rb, *_ = b.step(STRAIGHT)
        assert np.array_equal(oa, ob) and ra == rb
    a.close()


def test_box_corners_against_a_rotation():
    rng = np.random.default_rng(0)
    boxes = np.column_stack(
        [rng.normal(0, 10, 6), rng.normal(0, 3, 6), rng.uniform(-3, 3, 6), rng.uniform(1, 6, 6), rng.uniform(1, 3, 6)]
    )
    got = box_corners(boxes)
    for b, c in zip(boxes, got):
        rot = np.array([[math.cos(b[2]), -math.sin(b[2])], [math.sin(b[2]), math.cos(b[2])]])
        local = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]]) * 0.5 * b[3:5]
        np.testing.assert_allclose(c, local @ rot.T + b[:2], atol=1e-12)
    assert got.shape == (6, 4, 2)
    assert L.OTHER_DIM == 7  # the overlay's box layout (x, y, heading, length, width) follows the world's
