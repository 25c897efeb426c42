"""Headless rendering: one place that creates MuJoCo renderers and explains failures."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from sim import MUJOCO_GL, OutputError

HIDDEN_GROUP = 5  # geoms moved here are not drawn
CAR_GROUP = 1  # the car's own body and wheels: never in the front camera's view


class RenderError(OutputError):
    """No OpenGL backend could render."""


def make_renderer(model: mujoco.MjModel, height: int, width: int, fog: bool = True) -> mujoco.Renderer:
    """A renderer for ``model`` with fog on (unless ``fog`` is False) and shadows, reflections and the skybox off
    (each costs software rendering 10-40% of a frame and adds nothing the flow needs)."""
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # the bindings raise several types for a missing context
        raise RenderError(
            f"MUJOCO_GL={MUJOCO_GL} could not create an OpenGL context ({exc}). "
            "Install Mesa's EGL (libegl1) or set MUJOCO_GL=osmesa with libosmesa6."
        ) from exc
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    flags[mujoco.mjtRndFlag.mjRND_FOG] = int(fog)
    flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
    return renderer


class CulledView:
    """Draws the front camera with static scenery culled to [x - behind, x + ahead] m,
    and the sky in the fog colour.

    MuJoCo's renderer draws every geom, so a long road's roadside objects would cost
    software GL per frame in proportion to the road length. Far geoms (beyond the fog)
    are moved to a hidden group before each frame; only their geom_group changes.
    """

    def __init__(self, model: mujoco.MjModel, renderer: mujoco.Renderer, camera: str,
                 ahead_m: float, behind_m: float = 10.0):
        self.model, self.renderer, self.camera = model, renderer, camera
        static = (model.geom_bodyid == 0) & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
        self.ids = np.flatnonzero(static)
        self.x = model.geom_pos[self.ids, 0]
        self.reach = np.max(model.geom_size[self.ids], axis=1) if self.ids.size else np.zeros(0)
        self.ahead, self.behind = ahead_m, behind_m
        self.sky = np.round(np.asarray(model.vis.rgba.fog[:3]) * 255).astype(np.uint8)
        self._sky_img: np.ndarray | None = None
        self.option = mujoco.MjvOption()
        self.option.geomgroup[HIDDEN_GROUP] = 0
        self.option.geomgroup[CAR_GROUP] = 0

    def render(self, data: mujoco.MjData, x: float) -> np.ndarray:
        near = (self.x + self.reach > x - self.behind) & (self.x - self.reach < x + self.ahead)
        self.model.geom_group[self.ids] = np.where(near, 0, HIDDEN_GROUP)
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        rgb = self.renderer.render()
        # Nothing drawn there is sky. A skybox would cost software GL ~40% of the frame;
        # filling the empty (black) background with the fog colour costs ~0.1 ms.
        if self._sky_img is None or self._sky_img.shape != rgb.shape:
            self._sky_img = np.empty_like(rgb)
            self._sky_img[:] = self.sky
        empty = cv2.inRange(rgb, (0, 0, 0), (0, 0, 0))
        cv2.copyTo(self._sky_img, empty, rgb)
        return rgb
