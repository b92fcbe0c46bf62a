"""Things that produce logs: the sim episode runner, ROS 2 import, a live-robot recording API.

Recorders wrap the environment and the agent (as Gymnasium's ``RecordVideo``
wraps an env); the simulator and the agent never call a logger themselves.
The sim recorder arrives with the MCAP-log issue.
"""
