"""Headless-capable viewer that draws the ego's planned trajectory and the others' predictions.

highway-env's :class:`EnvViewer` draws the road and vehicles; :class:`IRPViewer` adds, on the same
world surface and before the frame is taken: the goal line (``s = GOAL_S``), the predicted
trajectories of the perceived participants (small blue dots) and the ego's current plan (a red
polyline with dots every policy step). ``render_mode="rgb_array"`` works without a display; do not set
``SDL_VIDEODRIVER=dummy`` (highway-env then disables drawing and frames are blank).
"""

from __future__ import annotations

import pygame
from highway_env.envs.common.graphics import EnvViewer
from highway_env.road.graphics import RoadGraphics

PLAN_COLOR = (220, 30, 30)
GOAL_COLOR = (30, 160, 30)
PREDICTION_COLOR = (60, 110, 230)


class IRPViewer(EnvViewer):
    """:class:`EnvViewer` plus the overlay of :meth:`envs.base.IRPEnv.overlay_points`."""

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

    def draw_overlay(self, surface) -> None:
        overlay = self.env.overlay_points()
        goal_x, (y_lo, y_hi) = overlay["goal_x"], overlay["road_y"]
        pygame.draw.line(surface, GOAL_COLOR, surface.pos2pix(goal_x, y_lo), surface.pos2pix(goal_x, y_hi), 2)
        for xy in overlay["predictions"]:
            for x, y in xy:
                pygame.draw.circle(surface, PREDICTION_COLOR, surface.pos2pix(x, y), 1)
        plan = overlay["plan"]
        if plan is not None and len(plan) >= 2:
            pix = [surface.pos2pix(x, y) for x, y in plan]
            pygame.draw.lines(surface, PLAN_COLOR, False, pix, 2)
            for p in pix[::2]:
                pygame.draw.circle(surface, PLAN_COLOR, p, 2)
