"""The simulated robot: the paper's arena in pymunk, as gymnasium envs and as a zenoh node.

Importing ``sim`` registers ``dqnbot/Figure8-v0`` and ``dqnbot/Oval-v0`` with gymnasium (where it
is installed). The envs import pymunk and gymnasium when first named, so that the parts that need
neither (``sim.config``, ``sim.reward``, ``sim.track.track_length``) work in a base install.
"""

from sim.config import SimConfig

try:
    import gymnasium as gym
except ImportError:  # a base install, without the sim extra
    gym = None

if gym is not None:
    for _id, _track in (("dqnbot/Figure8-v0", "figure8"), ("dqnbot/Oval-v0", "oval")):
        if _id not in gym.registry:
            gym.register(id=_id, entry_point="sim.env:RoadEnv", kwargs={"track": _track})


def __getattr__(name: str):
    if name == "RoadEnv":
        from sim.env import RoadEnv

        return RoadEnv
    if name == "VectorRoadEnv":
        from sim.vector_env import VectorRoadEnv

        return VectorRoadEnv
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


__all__ = ["RoadEnv", "SimConfig", "VectorRoadEnv"]
