"""Things that produce logs: the sim episode runner, ROS 2 import, a live-robot recording API.

Recorders wrap the environment and the agent (as Gymnasium's ``RecordVideo``
wraps an env); the simulator and the agent never call a logger themselves.
Sim recording is one job for every task kind (:mod:`recorders.task`,
:mod:`recorders.sim_record`); ObjectNav (:mod:`recorders.objectnav`) and GOAT
(:mod:`recorders.goat_record`) are the kinds.
"""
