"""lfo: learning multi-robot controller-selection policies from observations.

Axis glossary (leading axes first, every batched array follows it):

=========  ==========================================================
episode    one episode (or mission) of a batch
time       simulation step k (dt = robot.dt seconds)
robot      defender index, 0..N-1 (the leader is team.leader)
intruder   intruder index, 0..M-1
mode       controller index of the library (see lfo.world.controllers)
state      stacked SI positions of the team, 2N numbers (x0, y0, x1, ...)
=========  ==========================================================
"""
__version__ = "0.1.0"
