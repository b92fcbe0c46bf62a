"""The DORAEMON agent: pure logic over observations, never touching the simulator.

``Agent.step(observation, task) -> Decision``; the same code runs live, on a
robot's data and in replay.
"""
