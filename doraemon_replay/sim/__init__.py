"""The MuJoCo simulator: house compilation, RGB-D + segmentation rendering, motion, environment.

This is the only package that imports ``mujoco``; the agent, the world
layer, the log, replay, evaluators and the viewer never import it
(import-linter contracts in pyproject.toml, run by ``make lint``).
"""

import os

# mujoco picks its OpenGL backend when it is first imported: choose the headless one before
# any module of this package imports it (without it, a machine with no display gets glfw).
os.environ.setdefault("MUJOCO_GL", "egl")
