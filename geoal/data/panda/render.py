"""Offscreen frames of the Panda scene (MuJoCo's renderer)."""

from __future__ import annotations

import logging

import numpy as np

from geoal.data.panda.scene import PandaScene

log = logging.getLogger(__name__)


def render_frames(scene: PandaScene, qs: np.ndarray, n: int = 5, height: int = 240,
                  width: int = 320, shadows: bool = True) -> list[np.ndarray] | None:
    """n offscreen frames (H, W, 3) uint8 evenly along a joint path (T, 7), or None (with a
    logged warning) where no OpenGL is available. MuJoCo reads ``MUJOCO_GL`` (geoal sets
    ``egl`` unless it is set) when first imported. Shadows cost 7× the time of a frame with
    software OpenGL (0.19 vs 0.028 s, measured): videos go without."""
    try:
        renderer = scene.mj.Renderer(scene.model, height, width)
    except Exception as err:  # no GL context on this machine: frames are optional
        log.warning("no offscreen rendering (%s: %s); frames skipped", type(err).__name__, err)
        return None
    cam = scene.mj.MjvCamera()
    cam.lookat[:] = [0.45, 0.0, 0.2]
    cam.distance, cam.azimuth, cam.elevation = 1.8, 150.0, -25.0
    frames = []
    try:
        for k in np.linspace(0, len(qs) - 1, n).round().astype(int):
            scene.set(qs[k])
            renderer.update_scene(scene.data, camera=cam)
            renderer.scene.flags[scene.mj.mjtRndFlag.mjRND_SHADOW] = shadows
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames
