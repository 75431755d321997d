"""The environment's Zenoh session: finding a sim's envs, receiving their
observations (and maps), and answering them with actions.

Zenoh's callbacks only queue the payloads; decoding, de-duplication and
pairing each observation with its map happen in the caller's thread, in
`SimBus.wait`. Observations are de-duplicated on their header, as the
protocol asks (the sim re-sends an unanswered observation byte-identically
after `sim.action_timeout_ms`).
"""

from __future__ import annotations

import queue
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh

from .errors import SimNotAnsweringError
from .protocol import (
    ACTION_ENCODING,
    HeaderKey,
    Observation,
    ProtocolError,
    decode_map,
    decode_observation,
    encode_action,
    header_key,
)


@dataclass(frozen=True)
class SimBlock:
    """A live sim's block of env ids, from its liveliness token
    `{ns}/live/sim/{host}/{replica}/{first}/{count}`."""

    host: str
    replica: str
    first: int
    count: int

    @property
    def envs(self) -> range:
        return range(self.first, self.first + self.count)


@dataclass
class _Inbox:
    """One env's received, not yet consumed observations and maps."""

    seen: tuple[str, int, int] | None = None  # (run, episode, step) of the newest received
    fresh: deque[Observation] = field(default_factory=deque)
    maps: dict[HeaderKey, dict] = field(default_factory=dict)


def _newer(key: HeaderKey, seen: tuple[str, int, int] | None) -> bool:
    """Whether an observation is new to an env that has seen `seen`: a later
    step, or a step 0 after anything else (a restarted sim numbers its
    episodes from 0 again, docs/protocol.md)."""
    run, _, ep, step = key
    if seen is None or run != seen[0]:
        return True
    return (ep, step) > (seen[1], seen[2]) or (step == 0 and (ep, step) != (seen[1], seen[2]))


class SimBus:
    """A client session on the router at `endpoint`, under `namespace`."""

    def __init__(self, endpoint: str, namespace: str, *, maps: bool, timeout: float) -> None:
        self.endpoint = endpoint
        self.namespace = namespace
        self.maps = maps
        self.timeout = timeout
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/timeout_ms", str(int(timeout * 1000)))
        conf.insert_json5("connect/exit_on_failure", "true")
        try:
            self.session = zenoh.open(conf)
        except Exception as e:
            raise SimNotAnsweringError(f"no Zenoh router answered at {endpoint} within {timeout:.0f} s: {e}") from e
        self._queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._subs: list[zenoh.Subscriber] = []
        self._actions: dict[int, zenoh.Publisher] = {}
        self._inbox: dict[int, _Inbox] = {}
        self.run_id: str | None = None  # only observations of this run count (None: any)
        self.dropped = 0

    # -- discovery ---------------------------------------------------------

    def sims(self, wait: float) -> list[SimBlock]:
        """The live sims' blocks, waiting up to `wait` s for the first one."""
        prefix = f"{self.namespace}/live/sim/"
        deadline = time.monotonic() + wait
        while True:
            blocks = []
            for reply in self.session.liveliness().get(prefix + "**", timeout=2.0):
                sample = reply.ok
                if sample is None:
                    continue
                parts = str(sample.key_expr)[len(prefix) :].split("/")
                if len(parts) == 4 and parts[2].isdigit() and parts[3].isdigit():
                    blocks.append(SimBlock(parts[0], parts[1], int(parts[2]), int(parts[3])))
            if blocks or time.monotonic() >= deadline:
                return sorted(blocks, key=lambda b: b.first)
            time.sleep(0.1)

    # -- receiving ---------------------------------------------------------

    def listen(self, envs: Iterable[int]) -> None:
        """Subscribes to these envs' observations (and maps) and declares
        their action publishers."""
        for env in envs:
            if env in self._inbox:
                continue
            self._inbox[env] = _Inbox()
            ns = self.namespace
            self._subs.append(self.session.declare_subscriber(f"{ns}/sim/{env}/obs", self._enqueue("obs")))
            if self.maps:
                self._subs.append(self.session.declare_subscriber(f"{ns}/mapper/{env}/map", self._enqueue("map")))
            self._actions[env] = self.session.declare_publisher(
                f"{ns}/policy/{env}/action",
                encoding=zenoh.Encoding(ACTION_ENCODING),
                # As the services put: never dropped on a full link.
                congestion_control=zenoh.CongestionControl.BLOCK,
            )

    def _enqueue(self, kind: str) -> Callable[[zenoh.Sample], None]:
        q = self._queue

        def callback(sample: zenoh.Sample) -> None:
            q.put((kind, sample.payload.to_bytes()))

        return callback

    def forget(self, run_id: str | None) -> None:
        """Drops everything received so far; from now on only observations
        of `run_id` count (None: of any run)."""
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        for env in self._inbox:
            self._inbox[env] = _Inbox()
        self.run_id = run_id

    def _drain(self, block_s: float) -> None:
        """Files queued payloads into the inboxes, waiting up to `block_s`
        for the first."""
        try:
            kind, payload = self._queue.get(timeout=block_s) if block_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            return
        while True:
            self._file(kind, payload)
            try:
                kind, payload = self._queue.get_nowait()
            except queue.Empty:
                return

    def _file(self, kind: str, payload: bytes) -> None:
        try:
            if kind == "obs":
                obs = decode_observation(payload)
                box = self._inbox.get(obs.env_id)
                key = obs.key
                if box is None or (self.run_id is not None and key[0] != self.run_id):
                    return
                if _newer(key, box.seen):
                    box.seen = (key[0], key[2], key[3])
                    box.fresh.append(obs)
            else:
                m = decode_map(payload)
                key = header_key(m["header"])
                box = self._inbox.get(key[1])
                if box is None or (self.run_id is not None and key[0] != self.run_id):
                    return
                box.maps[key] = m
                if len(box.maps) > 64:  # maps of observations never consumed
                    for k in list(box.maps)[:-32]:
                        del box.maps[k]
        except ProtocolError:
            self.dropped += 1

    def _ready(self, env: int) -> Observation | None:
        box = self._inbox[env]
        if not box.fresh:
            return None
        obs = box.fresh[0]
        if self.maps:
            m = box.maps.get(obs.key)
            if m is None:
                return None
            obs.map = m
        return obs

    def wait(
        self,
        envs: Iterable[int],
        want: Callable[[Observation], bool] = lambda o: True,
        check: Callable[[], None] | None = None,
        what: str = "observation",
    ) -> dict[int, Observation]:
        """The next observation (with its map) of each env that passes
        `want`, consuming it and every earlier one; observations that fail
        `want` are consumed and passed over. `check` runs while waiting
        (e.g. to notice a service that exited). Raises SimNotAnsweringError
        after `timeout` s without one."""
        pending = set(envs)
        got: dict[int, Observation] = {}
        deadline = time.monotonic() + self.timeout
        while True:
            for env in list(pending):
                while (obs := self._ready(env)) is not None:
                    self._inbox[env].fresh.popleft()
                    self._inbox[env].maps.pop(obs.key, None)
                    if want(obs):
                        got[env] = obs
                        pending.discard(env)
                        break
            if not pending:
                return got
            left = deadline - time.monotonic()
            if left <= 0:
                self._timed_out(pending, what)
            if check is not None:
                check()
            self._drain(min(left, 0.25))

    def _timed_out(self, envs: set[int], what: str) -> None:
        waiting_maps = [e for e in envs if self._inbox[e].fresh]
        ns = self.namespace
        if waiting_maps:
            raise SimNotAnsweringError(
                f"no map from a mapper for env(s) {sorted(waiting_maps)} within {self.timeout:.0f} s "
                f"({ns}/mapper/<env>/map on {self.endpoint}): is a mast-mapper running? (or pass maps=False)"
            )
        raise SimNotAnsweringError(
            f"no {what} from the sim for env(s) {sorted(envs)} within {self.timeout:.0f} s "
            f"({ns}/sim/<env>/obs on {self.endpoint})"
        )

    # -- acting ------------------------------------------------------------

    def act(self, obs: Observation, action: int) -> None:
        """Answers `obs` with `action`."""
        self._actions[obs.env_id].put(encode_action(obs.header, action))

    def close(self) -> None:
        for e in [*self._subs, *self._actions.values()]:
            try:
                e.undeclare()
            except Exception:
                pass
        self._subs, self._actions = [], {}
        try:
            self.session.close()
        except Exception:
            pass
