"""The simulated robot: the paper's arena in pymunk, as gymnasium envs and as a zenoh node.

Importing ``sim`` registers ``dqnbot/Figure8-v0`` and ``dqnbot/Oval-v0`` with gymnasium.
"""

import gymnasium as gym

from sim.config import SimConfig
from sim.env import RoadEnv
from sim.vector_env import VectorRoadEnv

for _id, _track in (("dqnbot/Figure8-v0", "figure8"), ("dqnbot/Oval-v0", "oval")):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="sim.env:RoadEnv", kwargs={"track": _track})

__all__ = ["RoadEnv", "SimConfig", "VectorRoadEnv"]
