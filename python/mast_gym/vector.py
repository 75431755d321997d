"""The vector environment: every env of one mast-sim as a Gymnasium
`VectorEnv`, stepped together (the sim applies actions that arrive
together together and renders the envs in parallel).

Autoreset is Gymnasium's default, `AutoresetMode.NEXT_STEP`: the step that
ends an env's episode returns its last observation with `terminated` or
`truncated`; the next `step` ignores that env's action and returns the
first observation of its next episode (which the sim published right
after the last, unasked) with reward 0. `gymnasium.make_vec(
"mast/PointNav-v1", num_envs=N, ...)` builds one.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import logger, spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .driver import MAX_OFFSET, Driver, checked_render_mode
from .env import check_action
from .protocol import Observation, step_info, to_gym


class PointNavVectorEnv(VectorEnv):
    """All `num_envs` envs of one sim. Owned (no `connect`): starts a
    router and a sim of `sim.num_envs = num_envs` (and a mapper with
    `maps=True`); joined: the envs of the running sim at `connect`
    (`num_envs` must be that sim's count). Other arguments as
    `PointNavEnv`'s.

    `reset(seed=s)` (owned) plays dataset episode `s + k·num_envs + i` as
    sub-env `i`'s `k`-th episode: sub-env `i` starts as a single env
    reset with seed `s + i` does. A seed list must be `[s, s+1, ...]`.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        config: str | os.PathLike[str] | None = None,
        settings: Mapping[str, Any] | Sequence[str] | None = None,
        *,
        maps: bool = False,
        connect: str | None = None,
        namespace: str = "mast",
        bin_dir: str | os.PathLike[str] | None = None,
        timeout: float = 60.0,
        log_dir: str | os.PathLike[str] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = checked_render_mode(render_mode, self.metadata["render_modes"])
        self.maps = maps
        self._driver = Driver(
            num_envs=num_envs,
            connect=connect,
            namespace=namespace,
            maps=maps,
            config=config,
            settings=settings,
            bin_dir=bin_dir,
            timeout=timeout,
            log_dir=log_dir,
        )
        self.env_ids = list(self._driver.envs)
        self.num_envs = len(self.env_ids)
        self.single_observation_space: spaces.Dict = self._driver.observation_space
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False
        self._warned_seed = False

    @property
    def log_dir(self) -> str | None:
        """Where the services' logs are (owned mode)."""
        s = self._driver.system
        return str(s.log_dir) if s is not None else None

    def _batch(self, got: Mapping[int, Observation]) -> dict[str, np.ndarray]:
        per_env = [to_gym(got[e], self.maps) for e in self.env_ids]
        return {k: np.stack([o[k] for o in per_env]) for k in self.single_observation_space.keys()}

    def reset(
        self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        first = _first_seed(seed, self.num_envs)
        super().reset(seed=first)
        d = self._driver
        if first is not None and d.owned:
            offset = first % MAX_OFFSET
            fresh = all(e in d.pending for e in self.env_ids)
            if not (fresh and d.offset == offset):
                d.restart(offset)
        elif first is not None and not self._warned_seed:
            self._warned_seed = True
            logger.warn(
                "joined a running sim: reset(seed=...) seeds np_random only; "
                "the episodes are the sim's schedule (sim.episode_offset)"
            )
        got = d.advance({e: None for e in self.env_ids})
        self._autoreset[:] = False
        self._started = True
        infos: dict[str, Any] = {}
        for i, e in enumerate(self.env_ids):
            infos = self._add_info(infos, step_info(got[e]), i)
        return self._batch(got), infos

    def step(
        self, actions: Any
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        acts = np.asarray(actions)
        if acts.shape != (self.num_envs,):
            raise ValueError(f"actions of shape {acts.shape}: expected ({self.num_envs},), one per env")
        plan: dict[int, int | None] = {}
        for i, e in enumerate(self.env_ids):
            a = check_action(acts[i])
            plan[e] = None if self._autoreset[i] else a
        d = self._driver
        got = d.advance(plan)
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        truncated = np.zeros(self.num_envs, dtype=np.bool_)
        infos: dict[str, Any] = {}
        for i, e in enumerate(self.env_ids):
            obs = got[e]
            if plan[e] is not None:
                rewards[i] = obs.reward()
                truncated[i] = d.truncated(obs)
                terminated[i] = obs.done and not truncated[i]
            infos = self._add_info(infos, step_info(obs), i)
        self._autoreset = terminated | truncated
        return self._batch(got), rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array" or not self._started:
            return None
        return tuple(self._driver.current[e].rgb.copy() for e in self.env_ids)

    def close_extras(self, **kwargs: Any) -> None:
        """Stops the services this env started (the router, sim, mapper)."""
        self._driver.close()


def _first_seed(seed: int | Sequence[int] | None, n: int) -> int | None:
    """The sim's episode offset a reset seed stands for: an int, or the
    list `[s, s+1, ..., s+n-1]` Gymnasium derives from `s`."""
    if seed is None or isinstance(seed, (int, np.integer)):
        return None if seed is None else int(seed)
    seeds = [int(s) for s in seed]
    if len(seeds) != n or any(s != seeds[0] + i for i, s in enumerate(seeds)):
        raise ValueError(
            f"seed {seeds}: one sim plays every env's episodes from one offset; "
            f"pass an int s (or the list [s, s+1, ..., s+{n - 1}])"
        )
    return seeds[0]
