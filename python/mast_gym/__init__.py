"""mast_gym: PointNav in mast-sim as a Gymnasium environment, over Zenoh.

Importing it registers `mast/PointNav-v1`:

    import gymnasium as gym
    import mast_gym

    env = gym.make("mast/PointNav-v1", config="configs/tiny.toml")
    envs = gym.make_vec("mast/PointNav-v1", num_envs=4, config="configs/tiny.toml")

(`gym.make("mast_gym:mast/PointNav-v1", ...)` imports it on the way.)
Decisions and measurements: docs/python.md.
"""

from __future__ import annotations

import gymnasium

from .env import PointNavEnv
from .errors import (
    BinaryNotFoundError,
    InvalidActionError,
    MastGymError,
    ServiceExitedError,
    SimNotAnsweringError,
)
from .protocol import ACTION_NAMES, MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from .services import find_binary
from .vector import PointNavVectorEnv

ENV_ID = "mast/PointNav-v1"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="mast_gym.env:PointNavEnv",
        vector_entry_point="mast_gym.vector:PointNavVectorEnv",
        # Same seed and actions, same observations: the sim is deterministic.
        nondeterministic=False,
    )

__all__ = [
    "ENV_ID",
    "PointNavEnv",
    "PointNavVectorEnv",
    "MastGymError",
    "BinaryNotFoundError",
    "SimNotAnsweringError",
    "ServiceExitedError",
    "InvalidActionError",
    "find_binary",
    "STOP",
    "MOVE_FORWARD",
    "TURN_LEFT",
    "TURN_RIGHT",
    "ACTION_NAMES",
]
