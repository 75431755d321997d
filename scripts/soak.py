"""The soak behind scripts/soak: `mast train --record --respawn` for MINUTES,
a seeded SIGKILL of one service every KILL_EVERY seconds, every process's
RSS and open file descriptors sampled once a minute, then the checks:

- no service grows by more than 10 % after its first 5 minutes (per
  process: a respawned service is a new process with its own first minutes);
- the trainer keeps updating (no stretch longer than 3 minutes without a
  new PPO update);
- the recording holds every observation the sim said it published while
  the recorder was up (the recorder is not among the services killed: it is
  the instrument), per sim process;
- no ERROR line outside the 20 s after a kill.

Writes runs/soak/SEED/{samples.csv, kills.csv, report.md, rss.png} and
exits 1 if a check fails. Run through scripts/soak, which builds first.
"""

import argparse
import csv
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

# Settle time before a process's RSS counts as its baseline, and the growth
# allowed after it.
BASELINE_AFTER_S = 300
MAX_GROWTH = 0.10
# What may be killed. The recorder is left alone: it measures the rest.
KILLABLE = ["sim", "mapper", "policy", "trainer"]
# An ERROR line this soon after a kill is the kill's (a peer vanishing).
KILL_WINDOW_S = 20
# The trainer must publish an update at least this often.
MAX_UPDATE_GAP_S = 180

SERVICE_BY_EXE = {
    "mast-sim": "sim",
    "mast-mapper": "mapper",
    "mast-policy": "policy",
    "mast-trainer": "trainer",
}


def service_of(pid):
    """The service a child process is, from its command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    exe = os.path.basename(argv[0].decode(errors="replace"))
    if exe in SERVICE_BY_EXE:
        return SERVICE_BY_EXE[exe]
    if exe == "mast" and len(argv) > 1 and argv[1] == b"record":
        return "recorder"
    return None


def children(ppid):
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()
        if int(fields[1]) == ppid:
            out.append(int(d))
    return out


def processes(launcher):
    """{service: pid} of the launcher's children, and the launcher itself."""
    procs = {"launcher": launcher}
    for pid in children(launcher):
        s = service_of(pid)
        if s:
            procs[s] = pid
    return procs


def rss_kib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def open_fds(pid):
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def updates(run_dir):
    try:
        return sum(1 for _ in open(run_dir / "metrics.jsonl"))
    except OSError:
        return 0


def run(args, out):
    run_dir = out / "train"
    log_path = out / "train.log"
    mcap_path = out / "session.mcap"
    cmd = [
        args.mast, "train",
        "--variant", args.variant,
        "--config", args.config,
        "--steps", "1000000000",
        "--out", str(run_dir),
        "--record", str(mcap_path),
        "--respawn",
        "--run-id", f"soak-{args.seed}",
        "--router", args.router,
    ] + [x for s in args.set for x in ("--set", s)]
    print("soak:", " ".join(cmd), flush=True)
    log = open(log_path, "wb")
    train = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    rng = random.Random(args.seed)
    t0 = time.monotonic()
    end = t0 + args.minutes * 60
    next_sample, next_kill = t0 + 5, t0 + args.kill_every
    samples, kills, update_times = [], [], []
    last_updates = 0
    born = {}  # pid -> first time seen
    while time.monotonic() < end:
        if train.poll() is not None:
            raise SystemExit(f"soak: mast train exited early ({train.returncode}); see {log_path}")
        now = time.monotonic()
        u = updates(run_dir)
        if u > last_updates:
            update_times.append(now - t0)
            last_updates = u
        if now >= next_sample:
            for service, pid in processes(train.pid).items():
                born.setdefault(pid, now - t0)
                rss, fds = rss_kib(pid), open_fds(pid)
                if rss is not None:
                    samples.append((round(now - t0, 1), service, pid, round(now - t0 - born[pid], 1), rss, fds))
            print(f"soak: {(now - t0) / 60:.1f} min, {u} updates, "
                  + ", ".join(f"{s[1]} {s[4] // 1024} MiB" for s in samples if s[0] == round(now - t0, 1)),
                  flush=True)
            next_sample += 60
        if now >= next_kill:
            victim = rng.choice(KILLABLE)
            pid = processes(train.pid).get(victim)
            if pid:
                os.kill(pid, signal.SIGKILL)
                log.flush()
                kills.append([round(now - t0, 1), victim, pid, os.path.getsize(log_path), None])
                print(f"soak: {(now - t0) / 60:.1f} min: SIGKILL {victim} (pid {pid})", flush=True)
            next_kill += args.kill_every
        for k in kills:
            if k[4] is None and now - t0 >= k[0] + KILL_WINDOW_S:
                k[4] = os.path.getsize(log_path)
        time.sleep(1)
    for k in kills:
        if k[4] is None:
            k[4] = os.path.getsize(log_path)
    train.send_signal(signal.SIGINT)
    try:
        train.wait(timeout=120)
    except subprocess.TimeoutExpired:
        train.kill()
        raise SystemExit("soak: mast train did not stop within 120 s of SIGINT")
    log.close()
    with open(out / "samples.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "service", "pid", "age_s", "rss_kib", "fds"])
        w.writerows(samples)
    with open(out / "kills.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "service", "pid", "log_from", "log_to"])
        w.writerows(kills)
    return samples, kills, update_times, log_path, mcap_path


def check_growth(samples):
    """Per process alive past BASELINE_AFTER_S: (service, pid, base, peak, growth, fds range)."""
    by_pid = {}
    for t, service, pid, age, rss, fds in samples:
        by_pid.setdefault((service, pid), []).append((age, rss, fds))
    rows = []
    for (service, pid), ss in by_pid.items():
        late = [s for s in ss if s[0] >= BASELINE_AFTER_S]
        if len(late) < 2:
            continue
        base = late[0][1]
        peak = max(s[1] for s in late)
        fds = [s[2] for s in late if s[2] is not None]
        rows.append((service, pid, late[-1][0], base, peak, peak / base - 1, min(fds), max(fds)))
    return rows


def check_recording(mcap_path, namespace="mast"):
    """Per sim process (in recording order): observations recorded, the
    `observations` counter of its last status the recording holds, and that
    status's state (`stopping` for the one stopped at the end)."""
    import cbor2
    from mcap.reader import make_reader

    sims = []  # [recorded, last_counter, state of that status]
    in_episode = {}  # env -> (episode, step) of the current sim process
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            if topic.startswith(f"{namespace}/sim/") and topic.endswith("/obs"):
                h = cbor2.loads(message.data)["header"]
                env, ep, step = h["env_id"], h["episode_id"], h["step"]
                # A sim process starts every env at episode 0, step 0; a
                # live one never goes back there.
                restarted = ep == 0 and step == 0 and in_episode.get(env, (0, 0)) != (0, 0)
                if not sims or restarted:
                    sims.append([0, 0, None])
                    in_episode = {}
                in_episode[env] = (ep, step)
                sims[-1][0] += 1
            elif topic == f"{namespace}/sim/status" and sims:
                # A sim publishes its first observations before its first
                # heartbeat, on one session: the recorder sees them first.
                st = cbor2.loads(message.data)
                sims[-1][1] = st["counters"].get("observations", 0)
                sims[-1][2] = st["state"]
    return sims


def errors_outside_kills(log_path, kills):
    """ERROR lines of the run's log: those outside every kill's window (the
    log written in the KILL_WINDOW_S after it), and the count inside."""
    outside, inside, pos = [], 0, 0
    for line in Path(log_path).read_bytes().split(b"\n"):
        start = pos
        pos += len(line) + 1
        if b"ERROR" not in line:
            continue
        if any(k[3] <= start < k[4] for k in kills):
            inside += 1
        else:
            outside.append(line.decode(errors="replace"))
    return outside, inside


def plot(samples, kills, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    colours = {"sim": "C0", "mapper": "C1", "policy": "C2", "trainer": "C3", "recorder": "C4", "launcher": "C5"}
    by_pid = {}
    for t, service, pid, age, rss, fds in samples:
        by_pid.setdefault((service, pid), []).append((t / 60, rss / 1024))
    seen = set()
    for (service, pid), ss in sorted(by_pid.items()):
        xs, ys = zip(*ss)
        ax.plot(xs, ys, "-o", ms=2.5, color=colours.get(service, "k"),
                label=None if service in seen else service)
        seen.add(service)
    for t, service, _pid, _from, _to in kills:
        ax.axvline(t / 60, color=colours.get(service, "k"), alpha=0.25, lw=1)
    ax.set_xlabel("minutes (vertical lines: SIGKILL, coloured by service)")
    ax.set_ylabel("RSS, MiB")
    ax.set_yscale("log")
    ax.set_title("soak: RSS of every process (a respawned service is a new line)")
    ax.legend(loc="upper left", ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


SOAK_SECONDS = 0.0


def main():
    global SOAK_SECONDS
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("minutes", type=float)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--kill-every", type=float, default=120.0, help="seconds between kills")
    p.add_argument("--mast", default="target/release/mast")
    p.add_argument("--variant", default="mast")
    p.add_argument("--config", default="configs/tiny.toml")
    p.add_argument("--router", default="tcp/127.0.0.1:7470",
                   help="the run's router endpoint (not 7447, so that it runs beside `mast up`)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, help="default runs/soak/SEED")
    args = p.parse_args()
    SOAK_SECONDS = args.minutes * 60
    out = Path(args.out or f"runs/soak/{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    for f in out.iterdir():
        if f.is_file():
            f.unlink()
    samples, kills, update_times, log_path, mcap_path = run(args, out)

    failures, lines = [], []
    lines.append(f"# Soak, seed {args.seed}: {args.minutes:g} minutes, a SIGKILL every {args.kill_every:g} s\n")
    lines.append(f"`scripts/soak {args.minutes:g} {args.seed}`; {len(kills)} kills: "
                 + ", ".join(f"{k[1]} at {k[0] / 60:.1f} min" for k in kills) + ".\n")

    growth = check_growth(samples)
    lines.append("## Memory and file descriptors (processes alive past 5 minutes)\n")
    lines.append("| service | pid | lived, min | RSS at 5 min, MiB | peak after, MiB | growth | open fds |")
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for service, pid, age, base, peak, g, fmin, fmax in sorted(growth):
        lines.append(f"| {service} | {pid} | {age / 60:.1f} | {base / 1024:.1f} | {peak / 1024:.1f} | {g * 100:+.1f} % | {fmin}–{fmax} |")
        if g > MAX_GROWTH:
            failures.append(f"{service} (pid {pid}) grew {g * 100:.1f} % after its first 5 minutes")
    covered = {r[0] for r in growth}
    for s in ["sim", "mapper", "policy", "trainer", "recorder", "launcher"]:
        if s not in covered:
            lines.append(f"\n(no {s} process lived past 5 minutes)")
    lines.append("")

    gaps = [b - a for a, b in zip([0.0] + update_times, update_times + [SOAK_SECONDS])]
    longest = max(gaps) if gaps else SOAK_SECONDS
    lines.append(f"## Training\n\n{len(update_times)} PPO updates; the longest stretch without one: {longest:.0f} s.\n")
    if longest > MAX_UPDATE_GAP_S:
        failures.append(f"the trainer went {longest:.0f} s without an update (limit {MAX_UPDATE_GAP_S} s)")

    sims = check_recording(mcap_path)
    lines.append("## The recording against the sim's counters\n")
    lines.append("| sim process | observations recorded | `observations` in its last recorded status | recorded − counted |")
    lines.append("| ---: | ---: | ---: | ---: |")
    for i, (recorded, counted, state) in enumerate(sims):
        lines.append(f"| {i + 1} | {recorded} | {counted} ({state}) | {recorded - counted} |")
        if recorded < counted:
            failures.append(f"sim process {i + 1}: {counted - recorded} observations it published are not in the recording")
        # The last sim stops before the recorder does: its final status
        # counts everything it published.
        if state == "stopping" and recorded != counted:
            failures.append(f"sim process {i + 1}: stopped after {counted} observations, {recorded} recorded")
    if sims and sims[-1][2] != "stopping":
        failures.append("the recording lacks the last sim's final (stopping) status")
    sim_kills = sum(1 for k in kills if k[1] == "sim")
    if len(sims) != sim_kills + 1:
        failures.append(f"{len(sims)} sim processes in the recording, expected {sim_kills + 1} ({sim_kills} sim kills)")
    lines.append("")

    outside, inside = errors_outside_kills(log_path, kills)
    lines.append(f"## ERROR lines\n\n{inside} in the {KILL_WINDOW_S} s after a kill, {len(outside)} elsewhere.\n")
    for l in outside[:20]:
        lines.append(f"    {l}")
    if outside:
        failures.append(f"{len(outside)} ERROR lines outside the kills' windows (first: {outside[0][:200]})")

    try:
        plot(samples, kills, out / "rss.png")
        lines.append("\n![RSS over time](rss.png)\n")
    except Exception as e:  # the figure is a report, not a check
        lines.append(f"\n(no figure: {e})\n")
    lines.append("## Verdict\n")
    lines.append("PASS" if not failures else "FAIL:\n" + "\n".join(f"- {f}" for f in failures))
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
