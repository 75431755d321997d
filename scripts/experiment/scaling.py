"""Scale-out measured on this machine (docs/scaling.md): for each number
of worker hosts K, `scripts/hosts up K` (network namespaces on one bridge,
a router per host, a sim, a mapper and a policy per worker), a warm-up,
then a window of WINDOW seconds in which it reads
- the env steps every sim took (its status detail, through `mast health
  sim --this-host` inside the worker's namespace), so env-steps/s;
- the bytes on every host's veth link, both ways (the bridge side's
  counters in namespace mast-sw), per env step: into the trainer host
  (worker -> trainer) and, what the workers send beyond that, between
  worker routers;
- the CPU the whole machine spent (/proc/stat), per env step.
MODE "collect" leaves the trainer out (HOSTS_TRAINER=0): the workers'
ceiling; "train" runs it on host t as well. Needs root.

  experiment scaling OUT "KS" "MODES" [WINDOW]
  experiment scaling runs/scaling "1 2 3" "collect train" 60

Settings: SCALING_SET (default: 2 envs of 64 px per sim, the rgbd policy
on configs/tiny.toml), passed to scripts/hosts as HOSTS_SET; SCALING_WARMUP
(20 s); binaries as scripts/hosts finds them (MAST_BIN_DIR, else the
target directory's release/).
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

from runner import REPO, Results, log, target_dir

NAME = "scaling"
DEFAULT_SET = ("sim.num_envs=2 sim.camera.width=64 sim.camera.height=64 trainer.envs=2 "
               "trainer.threads=1 trainer.total_steps=100000000")
USER_HZ = 100.0


def hosts(*args: str, env: dict | None = None, check: bool = True) -> None:
    subprocess.run([str(REPO / "scripts/hosts"), *args], env={**os.environ, **(env or {})},
                   check=check, stdout=sys.stderr)


def steps_of(bin_dir: Path, host: str) -> int:
    """Env steps of host `host`'s sim so far (0 while it has none)."""
    p = subprocess.run(["ip", "netns", "exec", f"mast-{host}", "env", f"MAST_BUS__HOST={host}",
                        str(bin_dir / "mast"), "health", "sim", "--this-host",
                        "--connect", "tcp/127.0.0.1:7447", "--timeout-ms", "5000"],
                       capture_output=True, text=True)
    m = re.search(r"running: (\d+) steps", p.stdout)
    return int(m.group(1)) if m else 0


def link_bytes(host: str) -> tuple[int, int]:
    """rx and tx bytes of host `host`'s link as the bridge sees them (rx:
    what the host sent)."""
    p = subprocess.run(["ip", "netns", "exec", "mast-sw", "cat",
                        f"/sys/class/net/{host}-br/statistics/rx_bytes",
                        f"/sys/class/net/{host}-br/statistics/tx_bytes"],
                       capture_output=True, text=True, check=True)
    rx, tx = p.stdout.split()
    return int(rx), int(tx)


def cpu_ticks() -> tuple[int, int]:
    """Busy and idle ticks of the whole machine (/proc/stat; iowait counts
    as busy, as docs/scaling.md's figures were measured)."""
    f = [int(x) for x in open("/proc/stat").readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq = f[:7]
    return user + nice + system + iowait + irq + softirq, idle


def snapshot(bin_dir: Path, k: int) -> dict:
    workers = [f"w{i}" for i in range(1, k + 1)]
    return {"steps": sum(steps_of(bin_dir, w) for w in workers),
            "links": {h: link_bytes(h) for h in ["t", *workers]},
            "cpu": cpu_ticks(), "time": time.time()}


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__)
    out, ks, modes, *rest = argv
    window = float(rest[0]) if rest else 60.0
    warmup = float(os.environ.get("SCALING_WARMUP", "20"))
    bin_dir = Path(os.environ.get("MAST_BIN_DIR") or target_dir() / "release")
    hosts_env = {"HOSTS_SET": os.environ.get("SCALING_SET", DEFAULT_SET)}
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    results = Results(out, ["mode", "workers"])
    try:
        for mode in modes.split():
            for k in map(int, ks.split()):
                if results.done(mode=mode, workers=k):
                    continue
                hosts("down", check=False)
                log(NAME, f"{mode} with {k} worker host(s): up")
                hosts("up", str(k), str(out / f"{mode}-{k}"),
                      env={**hosts_env, "HOSTS_TRAINER": "0" if mode == "collect" else "1"})
                for i in range(1, k + 1):
                    for _ in range(120):
                        if steps_of(bin_dir, f"w{i}") > 0:
                            break
                        time.sleep(1)
                    else:
                        sys.exit(f"{NAME}: w{i}'s sim never stepped; see {out}/{mode}-{k}")
                time.sleep(warmup)
                a = snapshot(bin_dir, k)
                log(NAME, f"measuring {window:.0f} s")
                time.sleep(window)
                b = snapshot(bin_dir, k)
                hosts("down")
                row = measure(a, b, k)
                row.update(mode=mode, workers=k)
                results.add(row)
                log(NAME, f"{mode} {k}: {row}")
    finally:
        hosts("down", check=False)
    summary(results, out)


def measure(a: dict, b: dict, k: int) -> dict:
    steps = b["steps"] - a["steps"]
    secs = b["time"] - a["time"]
    if steps <= 0:
        sys.exit(f"{NAME}: no env step in the window")
    d = {h: (b["links"][h][0] - a["links"][h][0], b["links"][h][1] - a["links"][h][1])
         for h in a["links"]}
    to_trainer = d["t"][1]                               # what the bridge delivered to t
    workers = [d[f"w{i}"] for i in range(1, k + 1)]      # (sent by wI, received by wI)
    between = max(sum(s for s, _ in workers) - to_trainer, 0)
    per_link = sum(s + r for s, r in workers) / max(k, 1)
    busy = b["cpu"][0] - a["cpu"][0]
    idle = b["cpu"][1] - a["cpu"][1]
    return {"env_steps_per_s": round(steps / secs, 1),
            "bytes_per_step_to_trainer": round(to_trainer / steps),
            "bytes_per_step_between_workers": round(between / steps),
            "bytes_per_step_per_worker_link": round(per_link / steps),
            "cpu_ms_per_step": round(busy / USER_HZ * 1000 / steps, 2),
            "cpu_busy": round(busy / (busy + idle), 2)}


def summary(results: Results, out: Path) -> None:
    fields = ["mode", "workers", "env_steps_per_s", "bytes_per_step_to_trainer",
              "bytes_per_step_between_workers", "bytes_per_step_per_worker_link",
              "cpu_ms_per_step", "cpu_busy"]
    lines = ["| " + " | ".join(fields) + " |", "| " + " | ".join("---" for _ in fields) + " |"]
    lines += ["| " + " | ".join(str(r.get(f, "")) for f in fields) + " |" for r in results.rows]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
