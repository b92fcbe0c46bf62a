"""The MuJoCo simulator: house compilation, RGB-D + segmentation rendering, motion, environment.

This is the only package that imports ``mujoco``; evaluators and the viewer
read logs and never import it (enforced by ruff's banned-api rule).
"""

import os

# mujoco picks its OpenGL backend when it is first imported: choose the headless one before
# any module of this package imports it (without it, a machine with no display gets glfw).
os.environ.setdefault("MUJOCO_GL", "egl")
