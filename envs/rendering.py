"""Headless-capable viewer that draws the paper's Fig. RP live: predicted boxes and their Minkowski outlines.

highway-env's :class:`EnvViewer` draws the road and vehicles; :class:`IRPViewer` adds, on the same
world surface and before the frame is taken, what :meth:`envs.base.IRPEnv.overlay_points` returns:

- the goal line (``s = GOAL_S``);
- the others' predicted boxes (blue outlines) every ``box_every`` prediction steps over the horizon,
  with the predicted centres as small dots;
- the ego's current plan (a red polyline with dots every other policy step) and its boxes along the
  plan at the same steps (red outlines);
- under uncertainty propagation (``uncertainty=True``) each box's Minkowski-inflated outline (lighter,
  growing with the step as the covariance grows);
- a status line (time, speed, last reward, return, outcome) in the band above the road.

The view follows the ego along the road (``x``) and keeps the road's centre fixed on screen (``y``), so
the road fills the same band of every frame. ``render_mode="rgb_array"`` works without a display; do
not set ``SDL_VIDEODRIVER=dummy`` (highway-env then disables drawing and frames are blank).
"""

from __future__ import annotations

import numpy as np
import pygame
from highway_env.envs.common.graphics import EnvViewer
from highway_env.road.graphics import RoadGraphics

PLAN_COLOR = (220, 30, 30)
GOAL_COLOR = (30, 160, 30)
PREDICTION_COLOR = (60, 110, 230)
INFLATED_PREDICTION_COLOR = (150, 190, 255)
INFLATED_PLAN_COLOR = (255, 150, 120)
TEXT_COLOR = (245, 245, 245)
TEXT_SIZE = 22  # px, pygame's default font


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners ``[..., 4, 2]`` (m) of boxes ``[..., 5] = (x, y, heading, length, width)``.

    Corner ``j`` is ``c + (+-l/2) e1 + (+-w/2) e2`` with ``e1 = (cos h, sin h)``, ``e2 = (-sin h, cos h)``,
    in the order front-left, front-right, rear-right, rear-left (a closed outline).
    """
    b = np.asarray(boxes, dtype=np.float64)
    c, s = np.cos(b[..., 2]), np.sin(b[..., 2])
    hl, hw = 0.5 * b[..., 3], 0.5 * b[..., 4]
    sl = np.array([1.0, 1.0, -1.0, -1.0])
    sw = np.array([-1.0, 1.0, 1.0, -1.0])
    x = b[..., 0, None] + sl * (hl * c)[..., None] - sw * (hw * s)[..., None]
    y = b[..., 1, None] + sl * (hl * s)[..., None] + sw * (hw * c)[..., None]
    return np.stack([x, y], axis=-1)


class IRPViewer(EnvViewer):
    """:class:`EnvViewer` plus the overlay of :meth:`envs.base.IRPEnv.overlay_points` and a status line."""

    _font: pygame.font.Font | None = None  # per viewer; pygame.quit() (any env's close) invalidates it

    def window_position(self) -> np.ndarray:
        """World point at ``centering_position`` of the frame: the ego's ``x`` and the road's centre ``y``."""
        x = self.env.vehicle.position[0] if self.env.vehicle is not None else 0.0
        return np.array([x, 0.5 * sum(self.env.road.edges_y())])

    def get_image(self) -> np.ndarray:
        """The frame as an ``[H, W, 3]`` uint8 array (gymnasium's convention).

        ``pygame.image.tobytes`` copies the surface row by row in one call: ~0.3 ms for 1200x240 against
        ~3 ms for highway-env's ``surfarray.array3d`` and transpose; the pixels are the same.
        """
        surface = self.screen if self.config["render_agent"] and not self.offscreen else self.sim_surface
        w, h = surface.get_size()
        return np.frombuffer(bytearray(pygame.image.tobytes(surface, "RGB")), dtype=np.uint8).reshape(h, w, 3)

    def display(self) -> None:
        if not self.enabled:
            return
        surface = self.sim_surface
        surface.move_display_window_to(self.window_position())
        RoadGraphics.display(self.env.road, surface)
        RoadGraphics.display_road_objects(self.env.road, surface, offscreen=self.offscreen)
        RoadGraphics.display_traffic(
            self.env.road, surface, simulation_frequency=self.env.config["simulation_frequency"], offscreen=self.offscreen
        )
        self.draw_overlay(surface)
        if not self.offscreen:
            self.screen.blit(surface, (0, 0))
            if self.env.config["real_time_rendering"]:
                self.clock.tick(self.env.config["simulation_frequency"])
            pygame.display.flip()

    @staticmethod
    def _outlines(surface, boxes: np.ndarray | None, color, width: int = 1) -> None:
        """Closed outlines of boxes ``[..., 5]`` (m) on the world surface."""
        if boxes is None or boxes.size == 0:
            return
        corners = box_corners(boxes).reshape(-1, 4, 2)
        pix = ((corners - np.asarray(surface.origin, dtype=np.float64)) * surface.scaling).astype(int)  # as pos2pix
        for quad in pix.tolist():
            pygame.draw.polygon(surface, color, quad, width)

    def draw_overlay(self, surface) -> None:
        overlay = self.env.overlay_points()
        goal_x, (y_lo, y_hi) = overlay["goal_x"], overlay["road_y"]
        pygame.draw.line(surface, GOAL_COLOR, surface.pos2pix(goal_x, y_lo), surface.pos2pix(goal_x, y_hi), 2)
        self._outlines(surface, overlay["others_inflated"], INFLATED_PREDICTION_COLOR)
        self._outlines(surface, overlay["ego_inflated"], INFLATED_PLAN_COLOR)
        for xy in overlay["predictions"]:
            for x, y in xy:
                pygame.draw.circle(surface, PREDICTION_COLOR, surface.pos2pix(x, y), 1)
        self._outlines(surface, overlay["others_boxes"], PREDICTION_COLOR)
        plan = overlay["plan"]
        if plan is not None and len(plan) >= 2:
            pix = [surface.pos2pix(x, y) for x, y in plan]
            pygame.draw.lines(surface, PLAN_COLOR, False, pix, 2)
            for p in pix[::2]:
                pygame.draw.circle(surface, PLAN_COLOR, p, 2)
        self._outlines(surface, overlay["ego_boxes"], PLAN_COLOR)
        self.draw_text(surface, overlay["text"])

    def draw_text(self, surface, text: str) -> None:
        """The status line, left-aligned in the band above the road."""
        try:
            label = self._font.render(text, True, TEXT_COLOR)
        except (AttributeError, pygame.error):  # not created yet, or the font module was quit since
            pygame.font.init()
            self._font = pygame.font.Font(None, TEXT_SIZE)
            label = self._font.render(text, True, TEXT_COLOR)
        surface.blit(label, (8, 6))
