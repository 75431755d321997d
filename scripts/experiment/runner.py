"""What every experiment shares: which `mast` to run (built once, in one
target directory), a results file of one JSON object per finished run
that makes a stopped experiment go on where it stopped, `mast train` as a
subprocess with its closing figures read back, and progress lines.

An experiment is a plan: a list of runs, each with a key (the fields that
name it: a label, a variant, a seed, a round). `Results.done(key)` says
whether a run's row is in OUT/results.jsonl already; a run writes its row
only once it has finished, so a run cut off half way is run again.
"""
from __future__ import annotations

import csv
import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RESULTS_FILE = "results.jsonl"
# The results file the shell scripts wrote before this tool: read once,
# so that an experiment started by them goes on here.
LEGACY_RESULTS_FILE = "results.tsv"


def log(experiment: str, message: str) -> None:
    print(f"{experiment} {time.strftime('%H:%M:%S')}: {message}", file=sys.stderr, flush=True)


def target_dir() -> Path:
    """Where cargo builds: `$CARGO_TARGET_DIR`, else the checkout's
    `target/`, as scripts/mast has it (.ci/run sets `CARGO_TARGET_DIR`)."""
    return Path(os.environ.get("CARGO_TARGET_DIR") or REPO / "target")


def mast_binary(explicit: str | None, experiment: str) -> Path:
    """The `mast` an experiment runs: `explicit` (a copy set aside, with its
    services beside it, so that a build during a long experiment does not
    change what runs), else the workspace's, built here once through
    scripts/mast."""
    if explicit:
        mast = Path(explicit).resolve()
        if not mast.is_file():
            sys.exit(f"{experiment}: {explicit} is not a file (a `mast` binary with its services beside it)")
        missing = [s for s in ("mast-sim", "mast-mapper", "mast-policy", "mast-trainer")
                   if not (mast.parent / s).is_file()]
        if missing:
            sys.exit(f"{experiment}: {', '.join(missing)} not beside {mast}: `mast train` starts the services next to it")
        return mast
    log(experiment, f"building the workspace (release, into {target_dir()})")
    subprocess.run([str(REPO / "scripts/mast"), "--help"], stdout=subprocess.DEVNULL, check=True)
    return target_dir() / "release/mast"


def python() -> str:
    """The project's .venv interpreter (scripts/python-env makes it)."""
    return subprocess.run([str(REPO / "scripts/python-env")], capture_output=True, text=True,
                          check=True).stdout.strip()


def matplotlib():
    """matplotlib.pyplot with the Agg backend, installed into .venv when
    missing (it is not among the test requirements); None if that fails."""
    try:
        import matplotlib as mpl
    except ImportError:
        py = python()
        if Path(sys.executable).resolve() != Path(py).resolve():
            return None
        subprocess.run([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        "matplotlib==3.10.*"], check=False)
        try:
            import matplotlib as mpl
        except ImportError:
            return None
    mpl.use("Agg")
    import matplotlib.pyplot as plt
    return plt


class Results:
    """OUT/results.jsonl: one JSON object per finished run, holding its key
    fields and what was measured. Rows are appended as runs finish."""

    def __init__(self, out: Path, key: list[str]):
        self.path = Path(out) / RESULTS_FILE
        self.key = key
        self.rows: list[dict] = []
        if self.path.exists():
            text = self.path.read_text()
            if text and not text.endswith("\n"):
                # A row cut short by a hard stop: end its line, so the next
                # row starts on a line of its own.
                with open(self.path, "a") as f:
                    f.write("\n")
            for n, line in enumerate(text.splitlines(), 1):
                if not line.strip():
                    continue
                try:
                    self.rows.append(json.loads(line))
                except json.JSONDecodeError as e:
                    # A line cut short by a hard stop: the run it names is run again.
                    print(f"{self.path}:{n}: not JSON ({e}); that run counts as not done",
                          file=sys.stderr)
        elif (Path(out) / LEGACY_RESULTS_FILE).exists():
            legacy = Path(out) / LEGACY_RESULTS_FILE
            with open(legacy) as f:
                for r in csv.DictReader(f, delimiter="\t"):
                    self.add({k: _number(v) for k, v in r.items()})
            print(f"{legacy}: {len(self.rows)} earlier rows carried into {self.path}", file=sys.stderr)

    def _key_of(self, row: dict) -> tuple:
        return tuple(str(row.get(k)) for k in self.key)

    def done(self, **key) -> bool:
        want = tuple(str(key[k]) for k in self.key)
        return any(self._key_of(r) == want for r in self.rows)

    def add(self, row: dict) -> None:
        missing = [k for k in self.key if k not in row]
        if missing:
            raise ValueError(f"a results row without its key fields {missing}: {row}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
        self.rows.append(row)


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except (TypeError, ValueError):
            pass
    return text


def sets(settings: list[str]) -> list[str]:
    """`--set KEY=VALUE` flags for each of `settings`."""
    out: list[str] = []
    for kv in settings:
        if "=" not in kv:
            sys.exit(f"setting {kv!r} is not KEY=VALUE")
        out += ["--set", kv]
    return out


class RunFailed(Exception):
    pass


def run_logged(cmd: list[str], log_path: Path, env: dict | None = None) -> str:
    """Runs `cmd` with its stdout and stderr into `log_path` and returns
    them; a non-zero exit raises RunFailed, naming the log."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    full_env = None if env is None else {**os.environ, **env}
    with open(log_path, "w") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        p = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=full_env, cwd=REPO)
    text = log_path.read_text()
    if p.returncode != 0:
        tail = "\n".join(text.splitlines()[-15:])
        raise RunFailed(f"{shlex.join(cmd[:3])} … exited {p.returncode}; its log: {log_path}\n{tail}")
    return text


def last_metrics(run_dir: Path) -> dict:
    """The last line of a `mast train` run's metrics.jsonl."""
    lines = [l for l in (Path(run_dir) / "metrics.jsonl").read_text().splitlines() if l.strip()]
    if not lines:
        raise RunFailed(f"{run_dir}/metrics.jsonl has no update")
    return json.loads(lines[-1])


SERVICES = ["sim", "mapper", "policy", "trainer", "launcher"]


def closing_figures(log_text: str) -> dict:
    """The figures of `mast train`'s closing lines (docs/performance.md,
    "Seeing where a run waits"): `ms_SERVICE` and `ms_total` (CPU-ms per
    env step), `cpu_line` (that part as printed), `cores_busy` (the mean
    share over the cores), `learner_idle`."""
    out: dict = {}
    m = re.search(r"CPU-ms per env step: (.*?) \| total ([0-9.]+)", log_text)
    if m:
        for part in m.group(1).split(", "):
            name, value = part.rsplit(" ", 1)
            out[f"ms_{name}"] = float(value)
        out["ms_total"] = float(m.group(2))
        out["cpu_line"] = f"{m.group(1)} | total {m.group(2)}"
    m = re.search(r"cores busy ((?:[0-9]+ % ?)+)", log_text)
    if m:
        busy = [float(x) / 100 for x in re.findall(r"([0-9]+) %", m.group(1))]
        out["cores_busy"] = round(sum(busy) / len(busy), 3)
    m = re.search(r"learner idle ([0-9]+) %", log_text)
    if m:
        out["learner_idle"] = float(m.group(1)) / 100
    return out


def train(mast: Path, args: list[str], run_dir: Path, log_path: Path,
          env: dict | None = None) -> dict:
    """`mast train ARGS --out RUN_DIR`, logged; returns the run's figures:
    `secs` (wall), `env_steps`, `env_steps_per_s` (the env steps learned
    from over the trainer's seconds at its last update: the whole run,
    start-up included), `train_success` and the closing figures."""
    start = time.time()
    text = run_logged([str(mast), "train", *args, "--out", str(run_dir)], log_path, env)
    last = last_metrics(run_dir)
    row = {"secs": round(time.time() - start, 1), "env_steps": last["env_steps"],
           "env_steps_per_s": round(last["env_steps"] / last["seconds"], 1),
           "train_success": last.get("success")}
    row.update(closing_figures(text))
    row["evaluate"] = next((l[len("evaluate: "):] for l in text.splitlines()
                            if l.startswith("evaluate: ")), None)
    return row


def mean_std(xs: list[float], digits: int = 2, scale: float = 1.0) -> str:
    """"m ± s" (sample std) of `xs` times `scale`, or the one value."""
    import statistics
    xs = [scale * x for x in xs]
    if len(xs) > 1:
        return f"{statistics.mean(xs):.{digits}f} ± {statistics.stdev(xs):.{digits}f}"
    return f"{xs[0]:.{digits}f}"
