"""`mast/PointNav-v1`: one PointNav env of a mast-sim as a Gymnasium `Env`.

Without `connect` it starts its own router and sim (num_envs = 1, and a
mapper with `maps=True`); with `connect` it drives one env of a running
sim. See docs/python.md for how `reset(seed=...)` maps onto the sim's
episode schedule.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import logger, spaces

from .driver import MAX_OFFSET, Driver, checked_render_mode
from .errors import InvalidActionError
from .protocol import Observation, step_info, to_gym

#: A seeded reset this few episodes ahead of the schedule STOPs through the
#: episodes in between (one sim step each) instead of restarting the sim.
MAX_SKIP = 8


def check_action(action: Any) -> int:
    """`action` as an int in 0..3, or InvalidActionError."""
    a = action
    if isinstance(a, np.ndarray) and a.shape == ():
        a = a.item()
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
        raise InvalidActionError(
            f"action {action!r}: expected an integer in Discrete(4) "
            "(0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT)"
        )
    if not 0 <= int(a) <= 3:
        raise InvalidActionError(
            f"action {int(a)} is out of range: Discrete(4) is 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT"
        )
    return int(a)


class PointNavEnv(gym.Env[dict[str, np.ndarray], int]):
    """PointNav v1 in mast-sim over the bus.

    Observations: `rgb` (H×W×3 u8), `depth` (H×W×1 f32, metres),
    `semantic` (H×W u8, mpcat40 ids), `pointgoal` (distance m, angle rad,
    f32) and with `maps=True` the mapper's egocentric `semantic_map`
    (S×S×42 multi-hot u8) and `occupancy_map` (S×S u8: 0 unexplored,
    1 free, 2 obstacle). Actions: `Discrete(4)` in the protocol's order.
    The reward is the sum of the sim's terms (`info["reward_terms"]`);
    `terminated` on STOP, `truncated` at the sim's step limit;
    `info["metrics"]` on the last step.

    Args:
        config: TOML config file for the services it starts (e.g.
            configs/tiny.toml).
        settings: extra settings, `{"sim.camera.width": 64}` or
            `["sim.camera.width=64"]` (the services' `--set`).
        maps: also start (or, joined, read) the mapper's maps.
        connect: a running system's router (e.g. `tcp/127.0.0.1:7447`):
            join its sim instead of starting one.
        env_id: joined: which of the sim's envs to drive (default the
            lowest of the first sim's).
        namespace: key-expression prefix (`bus.namespace`).
        bin_dir: where `mast`, `mast-sim`, `mast-mapper` are (default
            `$MAST_BIN_DIR`, `$CARGO_TARGET_DIR/release`, `target/release`).
        timeout: seconds to wait for any answer (a liveness guard).
        log_dir: keep the services' logs here (default a temporary
            directory, removed on close).
        render_mode: None or "rgb_array" (the last RGB frame).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: str | os.PathLike[str] | None = None,
        settings: Mapping[str, Any] | Sequence[str] | None = None,
        *,
        maps: bool = False,
        connect: str | None = None,
        env_id: int | None = None,
        namespace: str = "mast",
        bin_dir: str | os.PathLike[str] | None = None,
        timeout: float = 60.0,
        log_dir: str | os.PathLike[str] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = checked_render_mode(render_mode, self.metadata["render_modes"])
        self.maps = maps
        self._driver = Driver(
            num_envs=None,
            connect=connect,
            namespace=namespace,
            maps=maps,
            config=config,
            settings=settings,
            bin_dir=bin_dir,
            timeout=timeout,
            log_dir=log_dir,
            first_env=env_id,
        )
        self.env_id = self._driver.envs[0]
        block = self._driver.block
        if block is not None and block.count > 1:
            logger.warn(
                f"the sim holds {block.count} envs; this env answers only env {self.env_id} "
                "(the sim re-sends the others' observations until someone answers): "
                "use the vector env (gymnasium.make_vec) to drive them all"
            )
        self.observation_space: spaces.Dict = self._driver.observation_space
        self.action_space = spaces.Discrete(4)
        self._obs: Observation | None = None
        self._warned_seed = False

    @property
    def log_dir(self) -> str | None:
        """Where the services' logs are (owned mode)."""
        s = self._driver.system
        return str(s.log_dir) if s is not None else None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        d, env = self._driver, self.env_id
        skip = 0
        if seed is not None and d.owned:
            target = int(seed) % MAX_OFFSET
            cur = d.current.get(env)
            if cur is not None and not cur.done and cur.step == 0 and d.dataset_episode(env, cur.episode_id) == target:
                # Already at the very start of that episode: nothing to undo.
                self._obs = cur
                return to_gym(cur, self.maps), step_info(cur)
            ahead = target - d.dataset_episode(env, d.next_episode_id(env))
            if 0 <= ahead <= MAX_SKIP:
                skip = ahead
            else:
                d.restart(target)
        elif seed is not None and not self._warned_seed:
            self._warned_seed = True
            logger.warn(
                "joined a running sim: reset(seed=...) seeds np_random only; "
                "the episodes are the sim's schedule (sim.episode_offset)"
            )
        obs = d.advance({env: None})[env]
        for _ in range(skip):
            obs = d.advance({env: None})[env]
        self._obs = obs
        return to_gym(obs, self.maps), step_info(obs)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = check_action(action)
        if self._obs is None or self._obs.done:
            raise gym.error.ResetNeeded("call reset() before step(), and after an episode ends")
        obs = self._driver.advance({self.env_id: a})[self.env_id]
        self._obs = obs
        truncated = self._driver.truncated(obs)
        terminated = obs.done and not truncated
        return to_gym(obs, self.maps), obs.reward(), bool(terminated), bool(truncated), step_info(obs)

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._obs is not None:
            return self._obs.rgb.copy()
        return None

    def close(self) -> None:
        """Stops the services this env started (the router, sim, mapper)."""
        self._driver.close()
        super().close()

