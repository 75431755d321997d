"""What scripts/net-faults measured: reads its run directory and writes
report.json and report.md into OUT.

    net-faults.py RUN_DIR OUT WORKERS

From the recording on the trainer host (log times are the recorder's clock,
the same as the events'): env steps per second in each phase (distinct
observation headers first seen in it), the longest gap between models the
trainer published, and after each heal the time until every env's next
new observation and until the next model. From the hosts' status and
logs: whether every process still runs and whether any panicked. From the
recorder's last line: whether the file holds every message it counted.
"""
import json
import re
import sys
from datetime import datetime, timezone
from pathlib import Path

import cbor2
from mcap.reader import make_reader

run, out, workers = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
events = {}
for line in (run / "events.tsv").read_text().splitlines():
    name, t = line.split("\t")
    events[name] = float(t)

first_seen = {}  # (env, episode, step) -> log time, s
models = []  # (log time, version)
messages = 0
with open(run / "recording.mcap", "rb") as f:
    for _schema, channel, message in make_reader(f).iter_messages():
        messages += 1
        t = message.log_time / 1e9
        if channel.topic.endswith("/obs"):
            h = cbor2.loads(message.data)["header"]
            key = (h["env_id"], h["episode_id"], h["step"])
            first_seen.setdefault(key, t)
        elif channel.topic.endswith("/trainer/weights"):
            models.append((t, cbor2.loads(message.data)["weights_version"]))
steps = sorted((t, key[0]) for key, t in first_seen.items())
envs = sorted({e for _, e in steps})


def rate(a, b):
    n = sum(1 for t, _ in steps if a <= t < b)
    return n / (b - a)


def longest_model_gap(a, b):
    times = [a] + [t for t, _ in models if a <= t < b] + [b]
    return max(y - x for x, y in zip(times, times[1:]))


phases = [
    ("clean", "clean", "degraded"),
    ("degraded", "degraded", "healed-degraded"),
    ("after degraded", "healed-degraded", "partition"),
    (f"partition (w1 cut off {events['healed-partition'] - events['partition']:.0f} s)", "partition", "healed-partition"),
    ("after partition", "healed-partition", "router"),
    ("router restart", "router", "healed-router"),
    ("after router restart", "healed-router", "end"),
]
clean = rate(events["clean"], events["degraded"])
rows = []
for name, a, b in phases:
    ta, tb = events[a], events[b]
    r = rate(ta, tb)
    rows.append({
        "phase": name,
        "seconds": round(tb - ta, 1),
        "env_steps_per_s": round(r, 1),
        "vs_clean": round(r / clean, 2) if clean else None,
        "models": sum(1 for t, _ in models if ta <= t < tb),
        "longest_gap_between_models_s": round(longest_model_gap(ta, tb), 1),
    })

recovery = []
for heal in ["healed-degraded", "healed-partition", "healed-router"]:
    t0 = events[heal]
    per_env = {}
    for t, e in steps:
        if t >= t0 and e not in per_env:
            per_env[e] = t - t0
    next_model = next((t - t0 for t, _ in models if t >= t0), None)
    recovery.append({
        "after": heal.replace("healed-", ""),
        "every_env_stepped_within_s": round(max(per_env.values()), 2) if len(per_env) == len(envs) else None,
        "envs_stepping": f"{len(per_env)} of {len(envs)}",
        "next_model_within_s": round(next_model, 2) if next_model is not None else None,
    })

# The cut-off host's own sim: did its envs go on stepping with its own
# mapper and policy while the trainer host could not see them?
w1_episodes = 0
for line in (run / "w1-sim.log").read_text(errors="replace").splitlines():
    m = re.match(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+)Z\s+INFO env \d+ episode", line)
    if m:
        t = datetime.strptime(m.group(1)[:26], "%Y-%m-%dT%H:%M:%S.%f").replace(tzinfo=timezone.utc).timestamp()
        if events["partition"] <= t < events["healed-partition"]:
            w1_episodes += 1



def tcp_counter(snapshot, name):
    """A TcpExt counter of a /proc/net/netstat copy, or None."""
    path = run / f"netstat-{snapshot}"
    if not path.exists():
        return None
    lines = path.read_text().splitlines()
    for head, values in zip(lines[::2], lines[1::2]):
        if head.startswith("TcpExt:"):
            row = dict(zip(head.split()[1:], values.split()[1:]))
            return int(row[name]) if name in row else None
    return None


def out_of_order(a, b):
    x, y = tcp_counter(a, "TCPOFOQueue"), tcp_counter(b, "TCPOFOQueue")
    return None if x is None or y is None else y - x


held = {}
for log in sorted(run.glob("w*-reorder.log")):
    m = re.findall(r"held (\d+) packets", log.read_text(errors="replace"))
    if m:
        held[log.name.split("-")[0]] = int(m[-1])
ofo = {"clean": out_of_order("clean", "degraded"), "degraded": out_of_order("degraded", "healed-degraded")}

status = (run / "status.txt").read_text().splitlines()
not_running = [line for line in status if "exited" in line]
panics = sorted(p.name for p in run.glob("*.log") if "panicked" in p.read_text(errors="replace"))
recorder_log = (run / "t-recorder.log").read_text(errors="replace")
m = re.findall(r"recorded (\d+) messages", recorder_log)
counted = int(m[-1]) if m else None

report = {
    "workers": workers,
    "envs": len(envs),
    "phases": rows,
    "recovery": recovery,
    "processes": len(status),
    "not_running": not_running,
    "panicked": panics,
    "w1_episodes_ended_while_cut_off": w1_episodes,
    "recorder_counted": counted,
    "reordered_packets_by_worker": held,
    "out_of_order_segments_on_t": ofo,
    "recording_holds": messages,
}
out.mkdir(parents=True, exist_ok=True)
(out / "report.json").write_text(json.dumps(report, indent=1) + "\n")

md = [f"{workers} worker hosts × 2 envs, trainer and recorder on host t; one sitting.", ""]
md += ["| phase | s | env-steps/s | vs clean | models | longest gap between models (s) |",
       "| --- | --- | --- | --- | --- | --- |"]
for r in rows:
    md.append(f"| {r['phase']} | {r['seconds']} | {r['env_steps_per_s']} | {r['vs_clean']} | "
              f"{r['models']} | {r['longest_gap_between_models_s']} |")
md += ["", "| after the heal of | every env stepped again within (s) | envs stepping | next model within (s) |",
       "| --- | --- | --- | --- |"]
for r in recovery:
    md.append(f"| {r['after']} | {r['every_env_stepped_within_s']} | {r['envs_stepping']} | "
              f"{r['next_model_within_s']} |")
md += ["",
       f"Processes still running at the end: {len(status) - len(not_running)} of {len(status)}"
       + (f" (not: {', '.join(not_running)})" if not_running else "") + ".",
       f"Logs with a panic: {', '.join(panics) if panics else 'none'}.",
       "Packets held back (reordered) during the degraded phase, by worker: "
       + (", ".join(f"{w} {n}" for w, n in held.items()) if held else "none") + "; "
       f"out-of-order segments the trainer host's TCP queued: {ofo['clean']} in the clean phase, "
       f"{ofo['degraded']} in the degraded one.",
       f"Episodes w1's sim ended while it was cut off (on its own mapper and policy): {w1_episodes}.",
       f"The recorder counted {counted} messages; the file holds {messages}."]
(out / "report.md").write_text("\n".join(md) + "\n")
print("\n".join(md))
