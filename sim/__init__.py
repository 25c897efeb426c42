"""Simulation: roads, vehicles, scenes and MuJoCo drives.

MUJOCO_GL is read once, here, before MuJoCo is imported anywhere in the package: it
defaults to ``egl`` (headless). ``sim.render.make_renderer`` fails loudly if the
backend cannot create a context.
"""

import os

MUJOCO_GL = os.environ.setdefault("MUJOCO_GL", "egl")


class OutputError(RuntimeError):
    """Frames cannot be rendered or a video cannot be written (backend or codec missing)."""
