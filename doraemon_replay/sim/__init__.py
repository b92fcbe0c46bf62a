"""The MuJoCo simulator: house compilation, RGB-D + segmentation rendering, motion, environment.

This is the only package that imports ``mujoco``; evaluators and the viewer
read logs and never import it (enforced by ruff's banned-api rule).
"""
