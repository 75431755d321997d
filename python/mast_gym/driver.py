"""What the single and the vector environment share: starting or joining a
sim, and moving a set of its envs on by one action or to their next
episode, without ever inventing an action the agent did not choose.

Owned mode (no `connect`): a LocalSystem of this environment's own, whose
sim holds envs `0 .. num_envs` and plays dataset episode
`g = episode_offset + k·num_envs + e` as env `e`'s `k`-th episode
(docs/sim.md); `restart(offset)` starts the sim again from another offset
under a fresh run id. Joined mode (`connect`): the envs of a running sim,
found by its liveliness token; its schedule is its own.
"""

from __future__ import annotations

import itertools
import os
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

from gymnasium import spaces

from .bus import SimBlock, SimBus
from .errors import SimNotAnsweringError
from .protocol import STOP, Observation, observation_space
from .services import LocalSystem

_runs = itertools.count(1)

#: `episode_offset` values stay below this, so that dataset episode indices
#: stay within the sim's u32 (docs/sim.md).
MAX_OFFSET = 2**31


def _shutdown(bus: SimBus, system: LocalSystem | None) -> None:
    bus.close()
    if system is not None:
        system.close()


def checked_render_mode(render_mode: str | None, supported: list[str]) -> str | None:
    """`render_mode` if the env supports it (None always is), else ValueError."""
    if render_mode is not None and render_mode not in supported:
        raise ValueError(f"render_mode {render_mode!r}: supported are None and {supported}")
    return render_mode


class Driver:
    """A Zenoh session on one sim, driving `envs` of it.

    `current[e]` is the observation env `e` last handed to the agent;
    `pending[e]` an episode's first observation received but not handed
    out yet (after a start or restart)."""

    def __init__(
        self,
        *,
        num_envs: int | None,
        connect: str | None,
        namespace: str,
        maps: bool,
        config: str | os.PathLike[str] | None,
        settings: Mapping[str, Any] | Sequence[str] | None,
        bin_dir: str | os.PathLike[str] | None,
        timeout: float,
        log_dir: str | os.PathLike[str] | None,
        first_env: int | None = None,
    ) -> None:
        if timeout <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        self.maps = maps
        self.system: LocalSystem | None = None
        self.offset = 0
        self.current: dict[int, Observation] = {}
        self.pending: dict[int, Observation] = {}
        self.last_action: dict[int, int] = {}
        self.block: SimBlock | None = None
        if connect is None:
            n = 1 if num_envs is None else int(num_envs)
            if not 1 <= n <= 1024:
                raise ValueError(f"num_envs must be in 1..=1024, got {num_envs}")
            self.offset = _initial_offset(settings)
            self.system = LocalSystem(
                num_envs=n,
                maps=maps,
                config=config,
                settings=settings,
                bin_dir=bin_dir,
                namespace=namespace,
                log_dir=log_dir,
                timeout=timeout,
            )
            try:
                self.bus = SimBus(self.system.endpoint, namespace, maps=maps, timeout=timeout)
            except BaseException:
                self.system.close()
                raise
            self.envs = list(range(n))
        else:
            if config is not None or settings:
                raise ValueError(
                    "config= and settings= configure a sim this environment starts; "
                    "with connect= the running sim's own settings apply"
                )
            self.bus = SimBus(connect, namespace, maps=maps, timeout=timeout)
            self.envs = []
        self._finalizer = weakref.finalize(self, _shutdown, self.bus, self.system)
        try:
            if self.system is not None:
                self.bus.listen(self.envs)
                self.restart(self.offset)
            else:
                self._join(num_envs, first_env)
            first = self.pending[self.envs[0]]
            self.observation_space: spaces.Dict = observation_space(first, maps)
        except BaseException:
            self.close()
            raise

    @property
    def owned(self) -> bool:
        return self.system is not None

    def _join(self, num_envs: int | None, first_env: int | None) -> None:
        bus = self.bus
        blocks = bus.sims(bus.timeout)
        if not blocks:
            raise SimNotAnsweringError(
                f"no sim on {bus.endpoint} under namespace {bus.namespace!r} within {bus.timeout:.0f} s "
                f"(no liveliness token {bus.namespace}/live/sim/**)"
            )
        want = blocks[0].first if first_env is None else first_env
        block = next((b for b in blocks if want in b.envs), None)
        if block is None:
            held = ", ".join(f"{b.first}..{b.first + b.count - 1}" for b in blocks)
            raise ValueError(f"no sim holds env {want} (the sims hold envs {held})")
        self.block = block
        if num_envs is None:
            self.envs = [want]
        else:
            if int(num_envs) != block.count or want != block.first:
                raise ValueError(
                    f"the sim {block.replica} holds envs {block.first}..{block.first + block.count - 1}: "
                    f"a vector env over it takes num_envs={block.count}"
                )
            self.envs = list(block.envs)
        bus.listen(self.envs)
        # The sim re-sends its pending observations after its action timeout.
        self.pending = bus.wait(self.envs, want=lambda o: not o.done, what="observation")

    def restart(self, offset: int) -> None:
        """Owned mode: starts the sim again, its envs playing dataset
        episodes from `offset`, and takes every env's first observation."""
        assert self.system is not None
        run_id = f"gym-{os.getpid()}-{next(_runs)}"
        self.system.stop_services()
        self.bus.forget(run_id)  # before the start: the first observations must not be missed
        self.system.start(offset, run_id)
        self.offset = offset
        self.current, self.last_action = {}, {}
        self.pending = self.bus.wait(self.envs, check=self.system.check, what="first observation")

    def check(self) -> None:
        if self.system is not None:
            self.system.check()

    def dataset_episode(self, env: int, episode_id: int) -> int:
        """Owned mode: the dataset episode `g` env `env` plays as its
        `episode_id`-th."""
        return self.offset + episode_id * len(self.envs) + env

    def next_episode_id(self, env: int) -> int:
        """The episode id env `env` plays after its current one."""
        if env in self.pending:
            return self.pending[env].episode_id
        return self.current[env].episode_id + 1

    def advance(self, plan: Mapping[int, int | None]) -> dict[int, Observation]:
        """Moves each env of `plan` on: by its action, or (None) to its next
        episode, ending a live one with STOP. All actions go out before any
        wait, so the sim applies them together. Returns each env's new
        observation (also in `current`)."""
        by_action, to_next = [], []
        for env, action in plan.items():
            cur = self.current.get(env)
            if action is None:
                if env in self.pending:
                    continue
                if cur is not None and not cur.done:
                    self.bus.act(cur, STOP)  # abandon the live episode
                to_next.append(env)
            else:
                if cur is None or cur.done:
                    raise RuntimeError(f"env {env} has no live episode to act in")
                self.bus.act(cur, action)
                self.last_action[env] = action
                by_action.append(env)
        got = self.bus.wait(by_action, check=self.check)
        got.update(self.bus.wait(to_next, want=lambda o: o.step == 0, check=self.check, what="episode start"))
        for env, action in plan.items():
            if action is None and env in self.pending:
                got[env] = self.pending.pop(env)
        for env in to_next:
            self.last_action.pop(env, None)
        self.current.update(got)
        return got

    def truncated(self, obs: Observation) -> bool:
        """An episode's end that is not a STOP: the sim's step limit."""
        return obs.done and self.last_action.get(obs.env_id) != STOP

    def close(self) -> None:
        """Stops every service this driver started; safe to call twice."""
        self._finalizer()


def _initial_offset(settings: Mapping[str, Any] | Sequence[str] | None) -> int:
    """`sim.episode_offset` from `settings`, if given there (else 0)."""
    if isinstance(settings, Mapping):
        value = settings.get("sim.episode_offset", 0)
    else:
        value = 0
        for s in settings or []:
            k, _, v = str(s).partition("=")
            if k.strip() == "sim.episode_offset":
                value = v.strip()
    try:
        return int(value) % MAX_OFFSET
    except ValueError as e:
        raise ValueError(f"sim.episode_offset must be an integer, got {value!r}") from e
