"""The part of the wire protocol (docs/protocol.md) the environment speaks.

Decodes `mast.Observation` and `mast.Map` CBOR messages into numpy, encodes
`mast.Action`, and turns an observation (and its map) into the Gymnasium
observation dict and its space. Nothing here touches the network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cbor2
import numpy as np
from gymnasium import spaces

PROTOCOL_VERSION = 1

#: Actions in the protocol's order (`mast.Action.action`).
STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
ACTION_NAMES = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")

ACTION_ENCODING = "application/cbor;mast.Action/v1"

#: mpcat40 class ids 0 (void) .. 41 (unlabeled): bits of a semantic map cell.
NUM_CLASSES = 42

_DTYPES = {"u8": np.dtype("u1"), "u16": np.dtype("<u2"), "f32": np.dtype("<f4"), "u64": np.dtype("<u8")}

#: A header's identity: (run_id, env_id, episode_id, step).
HeaderKey = tuple[str, int, int, int]


class ProtocolError(ValueError):
    """A message that does not follow docs/protocol.md (dropped, as the
    services drop such messages)."""


def tensor(t: dict[str, Any]) -> np.ndarray:
    """A protocol tensor `{shape, dtype, data}` as a read-only numpy view."""
    try:
        dtype = _DTYPES[t["dtype"]]
    except KeyError as e:
        raise ProtocolError(f"unknown tensor dtype {t.get('dtype')!r}") from e
    shape = tuple(int(s) for s in t["shape"])
    data = t["data"]
    if len(data) != dtype.itemsize * math.prod(shape):
        raise ProtocolError(f"tensor data of {len(data)} bytes does not fill {shape} {t['dtype']}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def header_key(header: dict[str, Any]) -> HeaderKey:
    """The identity receivers de-duplicate on."""
    return (str(header["run_id"]), int(header["env_id"]), int(header["episode_id"]), int(header["step"]))


@dataclass
class Observation:
    """One decoded `mast.Observation`, with the `mast.Map` built from it
    when maps are asked for."""

    header: dict[str, Any]
    episode: dict[str, Any]
    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    camera: dict[str, Any]
    goal: dict[str, float]
    reward_terms: dict[str, float]
    collided: bool
    done: bool
    metrics: dict[str, Any] | None
    map: dict[str, Any] | None = None

    @property
    def key(self) -> HeaderKey:
        return header_key(self.header)

    @property
    def env_id(self) -> int:
        return int(self.header["env_id"])

    @property
    def episode_id(self) -> int:
        return int(self.header["episode_id"])

    @property
    def step(self) -> int:
        return int(self.header["step"])

    def reward(self) -> float:
        """The PointNav reward: the sum of every term the message carries,
        in f32 and in the message's order, which is the order
        `RewardTerms::total` (crates/msgs) adds them in: a term added there
        counts here without a change."""
        total = np.float32(0.0)
        for value in self.reward_terms.values():
            total = np.float32(total + np.float32(value))
        return float(total)


def decode_observation(payload: bytes) -> Observation:
    """Decodes a `mast.Observation`; raises ProtocolError on anything else."""
    try:
        m = cbor2.loads(payload)
        header = m["header"]
        if header["version"] != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol version {header['version']}, expected {PROTOCOL_VERSION}")
        return Observation(
            header=header,
            episode=m["episode"],
            rgb=tensor(m["rgb"]),
            depth=tensor(m["depth"]),
            semantic=tensor(m["semantic"]),
            camera=m["camera"],
            goal=m["goal"],
            reward_terms=m["reward"],
            collided=bool(m["collided"]),
            done=bool(m["done"]),
            metrics=m.get("metrics"),
        )
    except ProtocolError:
        raise
    except Exception as e:  # malformed CBOR, missing fields
        raise ProtocolError(f"not a mast.Observation: {e!r}") from e


def decode_map(payload: bytes) -> dict[str, Any]:
    """Decodes a `mast.Map` into `{header, semantic, occupancy, coverage}`."""
    try:
        m = cbor2.loads(payload)
        if m["header"]["version"] != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol version {m['header']['version']}")
        return {
            "header": m["header"],
            "semantic": tensor(m["semantic"]),
            "occupancy": tensor(m["occupancy"]),
            "coverage": m["coverage"],
        }
    except ProtocolError:
        raise
    except Exception as e:
        raise ProtocolError(f"not a mast.Map: {e!r}") from e


def encode_action(header: dict[str, Any], action: int) -> bytes:
    """A `mast.Action` answering the observation with this header."""
    return cbor2.dumps({"header": header, "action": int(action), "behaviour": None})


def observation_space(first: Observation, maps: bool) -> spaces.Dict:
    """The Dict space of observations shaped like `first` (and its map)."""
    h, w = first.rgb.shape[:2]
    max_depth = float(first.camera["max_depth"])
    far = np.finfo(np.float32).max
    d: dict[str, spaces.Space[Any]] = {
        "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
        "depth": spaces.Box(0.0, max_depth, (h, w, 1), np.float32),
        "semantic": spaces.Box(0, NUM_CLASSES - 1, (h, w), np.uint8),
        # (distance in metres, bearing in radians, positive to the left)
        "pointgoal": spaces.Box(np.array([0.0, -np.pi], np.float32), np.array([far, np.pi], np.float32), (2,), np.float32),
    }
    if maps:
        if first.map is None:
            raise ValueError("maps asked for but the first observation has no map")
        s = first.map["occupancy"].shape
        d["semantic_map"] = spaces.Box(0, 1, (*s, NUM_CLASSES), np.uint8)
        d["occupancy_map"] = spaces.Box(0, 2, s, np.uint8)
    return spaces.Dict(d)


_BITS = np.arange(NUM_CLASSES, dtype=np.uint64)


def to_gym(obs: Observation, maps: bool) -> dict[str, np.ndarray]:
    """The observation dict the environment returns: fresh, writable arrays
    (a caller may keep or modify them)."""
    out = {
        "rgb": obs.rgb.copy(),
        "depth": obs.depth.copy(),
        "semantic": obs.semantic.reshape(obs.semantic.shape[:2]).copy(),
        "pointgoal": np.array([obs.goal["distance"], obs.goal["angle"]], dtype=np.float32),
    }
    if maps:
        assert obs.map is not None
        bits = obs.map["semantic"]
        # The bag of classes per cell as multi-hot channels, as the model's
        # features encode it (crates/model/src/features.rs).
        out["semantic_map"] = ((bits[..., None] >> _BITS) & np.uint64(1)).astype(np.uint8)
        out["occupancy_map"] = obs.map["occupancy"].copy()
    return out


def step_info(obs: Observation) -> dict[str, Any]:
    """The info dict of an observation: the dataset episode, the step, the
    reward's terms, the collision flag and, on an episode's last step, the
    sim's metrics. Deterministic: nothing in it depends on timing or run ids."""
    info: dict[str, Any] = {
        "episode": {
            "split": str(obs.episode["split"]),
            "house": int(obs.episode["house"]),
            "index": int(obs.episode["index"]),
        },
        "step": obs.step,
        "reward_terms": {k: float(v) for k, v in obs.reward_terms.items()},
        "collided": obs.collided,
    }
    if obs.done and obs.metrics is not None:
        m = obs.metrics
        info["metrics"] = {
            "success": bool(m["success"]),
            "spl": float(m["spl"]),
            "soft_spl": float(m["soft_spl"]),
            "distance_to_goal": float(m["distance_to_goal"]),
            "geodesic_distance": float(m["geodesic_distance"]),
            "path_length": float(m["path_length"]),
            "steps": int(m["steps"]),
            "collisions": int(m["collisions"]),
        }
    return info
