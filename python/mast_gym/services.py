"""Starting the services an environment owns: a Zenoh router (`mast
router`), `mast-sim` and, when maps are asked for, `mast-mapper`, as child
processes on loopback, the way `mast up` runs them (src/launcher.rs).

Binaries are found in, first match wins: the `bin_dir` argument (then only
there), `$MAST_BIN_DIR`, `$CARGO_TARGET_DIR/release`, this checkout's
`target/release`, `./target/release`, and `$PATH`. Each child's output
goes to a log file (`<log_dir>/<name>.log`); on Linux each is started
under `setpriv --pdeathsig TERM` when available, so a child also stops if
the Python process dies without closing the environment.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import BinaryNotFoundError, ServiceExitedError, SimNotAnsweringError

#: How long a child gets to exit after SIGTERM before it is killed (s).
GRACE_S = 5.0

_REPO = Path(__file__).resolve().parents[2]


def binary_dirs(bin_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """The directories searched for service binaries, in order."""
    if bin_dir is not None:
        return [Path(bin_dir)]
    dirs: list[Path] = []
    if os.environ.get("MAST_BIN_DIR"):
        dirs.append(Path(os.environ["MAST_BIN_DIR"]))
    if os.environ.get("CARGO_TARGET_DIR"):
        dirs.append(Path(os.environ["CARGO_TARGET_DIR"]) / "release")
    if (_REPO / "Cargo.toml").is_file():
        dirs.append(_REPO / "target" / "release")
    dirs.append(Path.cwd() / "target" / "release")
    return list(dict.fromkeys(dirs))  # each once, in order


def find_binary(name: str, bin_dir: str | os.PathLike[str] | None = None) -> Path:
    """The path of the service binary `name` (e.g. `mast-sim`)."""
    exe = name + (".exe" if sys.platform == "win32" else "")
    dirs = binary_dirs(bin_dir)
    for d in dirs:
        p = d / exe
        if p.is_file() and os.access(p, os.X_OK):
            return p
    if bin_dir is None:
        found = shutil.which(exe)
        if found:
            return Path(found)
    where = ", ".join(str(d) for d in dirs) + ("" if bin_dir is not None else ", $PATH")
    raise BinaryNotFoundError(
        f"{exe} not found (looked in {where}); build it with `cargo build --release --workspace`, "
        "or pass bin_dir= / set MAST_BIN_DIR to the directory holding it"
    )


def toml_value(v: Any) -> str:
    """A Python value as the TOML a `--set KEY=VALUE` flag takes."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as a TOML value")


def set_flags(settings: Mapping[str, Any] | Sequence[str] | None) -> list[str]:
    """`--set` flags from `{"sim.num_envs": 4}` or `["sim.num_envs=4"]`."""
    if not settings:
        return []
    if isinstance(settings, Mapping):
        items = [f"{k}={toml_value(v)}" for k, v in settings.items()]
    else:
        items = [str(s) for s in settings]
    flags: list[str] = []
    for s in items:
        if "=" not in s:
            raise ValueError(f"setting {s!r}: expected KEY=VALUE, e.g. sim.num_envs=4")
        flags += ["--set", s]
    return flags


def free_port() -> int:
    """A loopback TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class Child:
    """A service process with its output in a log file."""

    def __init__(self, name: str, argv: list[str], log: Path) -> None:
        self.name = name
        self.log = log
        prefix: list[str] = []
        setpriv = shutil.which("setpriv") if sys.platform.startswith("linux") else None
        if setpriv:
            prefix = [setpriv, "--pdeathsig", "TERM", "--"]
        with open(log, "ab") as out:
            self.proc = subprocess.Popen(
                prefix + argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )

    def running(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])

    def check(self) -> None:
        """Raises ServiceExitedError if the process has exited."""
        code = self.proc.poll()
        if code is not None:
            raise ServiceExitedError(
                f"{self.name} exited with status {code}; the end of {self.log}:\n{self.log_tail()}"
            )

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after GRACE_S; reaps the process."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class LocalSystem:
    """A router on a free loopback port and the sim (and mapper) connected
    to it, restartable with another episode offset and run id.

    `sim_settings` are forced on the sim after the user's `config` and
    `settings`: `sim.num_envs`, `sim.first_env = 0` (no claim: the router
    is this environment's own) and `sim.episode_offset`.
    """

    def __init__(
        self,
        *,
        num_envs: int,
        maps: bool,
        config: str | os.PathLike[str] | None = None,
        settings: Mapping[str, Any] | Sequence[str] | None = None,
        bin_dir: str | os.PathLike[str] | None = None,
        namespace: str = "mast",
        log_dir: str | os.PathLike[str] | None = None,
        timeout: float = 60.0,
    ) -> None:
        self.num_envs = num_envs
        self.maps = maps
        self.namespace = namespace
        self.timeout = timeout
        self._mast = find_binary("mast", bin_dir)
        self._sim = find_binary("mast-sim", bin_dir)
        self._mapper = find_binary("mast-mapper", bin_dir) if maps else None
        if config is not None and not Path(config).is_file():
            raise FileNotFoundError(f"config {config}: no such file")
        self._common = (["--config", str(Path(config).resolve())] if config is not None else []) + set_flags(settings)
        self._tmp = None if log_dir is not None else tempfile.TemporaryDirectory(prefix="mast-gym-")
        self.log_dir = Path(log_dir) if log_dir is not None else Path(self._tmp.name)  # type: ignore[union-attr]
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._services: list[Child] = []
        self._router = self._start_router()

    def _start_router(self) -> Child:
        deadline = time.monotonic() + self.timeout
        for _ in range(3):  # another process may take the port in between
            port = free_port()
            self.endpoint = f"tcp/127.0.0.1:{port}"
            router = Child("router", [str(self._mast), "router", "--listen", self.endpoint], self.log_dir / "router.log")
            while time.monotonic() < deadline and router.running():
                if _port_open(port):
                    return router
                time.sleep(0.02)
            if router.running():
                router.stop()
                break
        raise SimNotAnsweringError(
            f"the router ({self._mast} router --listen {self.endpoint}) did not listen within "
            f"{self.timeout:.0f} s; see {self.log_dir / 'router.log'}"
        )

    def start(self, episode_offset: int, run_id: str) -> None:
        """(Re)starts the sim (and mapper) under `run_id`, playing episodes
        from `episode_offset`."""
        self.stop_services()
        conn = ["--connect", self.endpoint, "--namespace", self.namespace, "--run-id", run_id]
        forced = set_flags(
            {"sim.num_envs": self.num_envs, "sim.first_env": 0, "sim.episode_offset": int(episode_offset)}
        )
        if self._mapper is not None:
            self._services.append(
                Child("mapper", [str(self._mapper), *conn, *self._common, *forced], self.log_dir / "mapper.log")
            )
        self._services.append(Child("sim", [str(self._sim), *conn, *self._common, *forced], self.log_dir / "sim.log"))

    def check(self) -> None:
        """Raises ServiceExitedError if the router or a service has exited."""
        self._router.check()
        for c in self._services:
            c.check()

    def stop_services(self) -> None:
        """Stops the sim and the mapper (the router stays)."""
        for c in reversed(self._services):
            c.stop()
        self._services = []

    def close(self) -> None:
        """Stops every child and removes the temporary log directory."""
        self.stop_services()
        self._router.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
