"""The house world without the simulator: specs, generation, 2D geometry, navigation grid.

Everything here is plain numpy and scipy, so the log readers and the viewer
can rebuild a house's geometry from the spec stored in a log without MuJoCo.
"""
