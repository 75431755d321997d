"""The paper's ablation (Table II) on this machine: trains every variant
with the same budget, over one or more training seeds, scores each final
model with `mast eval` on the same held-out episodes (plus the goal
follower, the random agent and the oracle), scores kept snapshots for
learning curves, and writes a Markdown table next to the paper's numbers
and one figure of val curves with a band over training seeds.

  experiment ablation [STEPS] [OUT_DIR] [extra mast train/eval args...]
  experiment ablation 20000 runs/ablation --config configs/tiny.toml
  ABLATION_RUNS="rgbd:3 rgbd-occ:3 mast:3 rgbd-exp:1 rgbd-sem:1 rgbd-occ-att:1" \\
    ABLATION_EPISODES=100 experiment ablation 150000 docs/data/table2-rooms --config configs/rooms.toml

Settings (environment):
  ABLATION_RUNS          "RUN:TRAINING_SEEDS ..." (default: the six
                         variants, 1 seed each). RUN is a variant, or
                         LABEL=VARIANT,set:KEY=VALUE[,set:KEY=VALUE…] for
                         a variant with settings of its own, e.g.
                         mast-rings=mast,set:model.map_position=rings:3.
                         Runs go seed by seed (every run's seed 0, then
                         seed 1, ...), in the order given, so a stopped
                         ablation has the comparison of the first runs
                         first.
  ABLATION_EPISODES (40), ABLATION_SEEDS (2)
                         val episodes and evaluation seeds of a final model.
  ABLATION_CURVE_EPISODES (= ABLATION_EPISODES), ABLATION_CURVE_SEEDS (1)
                         the same for the snapshots of the learning curves.
  ABLATION_MODEL_EVERY (20)  keep a model every N updates (trainer.keep_models_every).
  ABLATION_WORK (OUT_DIR/work)  run directories (checkpoints, snapshots):
                         large, never needed again once a run is scored.
  ABLATION_MAST          run that `mast` binary (its services beside it)
                         instead of building.
  ABLATION_PAUSE         a file: while it exists, the next run waits to
                         start (the one running goes on), so a
                         measurement can have the machine to itself
                         between runs without losing one.
  ABLATION_FORCE=1       train and score again runs that are done.

OUT_DIR keeps only small files, so it can be committed: results.jsonl (a
row per scored run); per run (V-sS = run V, training seed S)
V-sS.eval.json (the final model), V-sS.steps.tsv (env steps, training
success and reward per update), V-sS.run.json (budget, wall seconds,
settings), V-sS.curves.png (the run's training curves and diagnostics),
curve/V-sS-update-N.eval.json; baselines.eval.json; val-episodes.jsonl
(the val episodes scored on) and val-geodesic.png (their geodesic
distances); table.md, curve.md and curves.png (redrawn as each run is
scored). A run whose row is in
results.jsonl (or, from before that file, whose V-sS.eval.json is there)
is not trained again, and a snapshot already scored is not scored again,
so an interrupted ablation goes on where it stopped, on this machine or on
a clone of the commit that holds OUT_DIR. A run interrupted mid-training
starts again.
"""
from __future__ import annotations

import glob
import json
import os
import re
import shutil
import statistics
import sys
import time
from pathlib import Path

from runner import Results, log as log_as, mast_binary, matplotlib, mean_std, run_logged, train

NAME = "ablation"
# The paper's Table II (SPL %, Success %; Matterport3D, 14 M steps of PPO);
# rgbd-occ (exp4nav's agent) is from its Table I.
PAPER = {"rgbd": (34.0, 51.0), "rgbd-exp": (38.0, 53.0), "rgbd-sem": (41.0, 49.0),
         "rgbd-occ": (43.0, 52.0), "rgbd-occ-att": (44.0, 52.0), "mast": (47.0, 54.0)}
DEFAULT_RUNS = "rgbd:1 rgbd-exp:1 rgbd-sem:1 rgbd-occ:1 rgbd-occ-att:1 mast:1"
# The cpu preset's camera, which every model here reads.
CAMERA = ["--set", "sim.camera.width=64", "--set", "sim.camera.height=64"]


def log(message: str) -> None:
    log_as(NAME, message)


def parse_runs(text: str) -> list[tuple[str, str, list[str], int]]:
    """ABLATION_RUNS -> [(label, variant, --set flags, training seeds)]."""
    runs = []
    for spec in text.split():
        name, _, n = spec.rpartition(":")
        if not name or not n.isdigit():
            sys.exit(f"{NAME}: run {spec!r} is not RUN:TRAINING_SEEDS")
        label, _, rest = name.partition("=")
        variant, *parts = (rest or label).split(",")
        flags = []
        for part in parts:
            if not part.startswith("set:"):
                sys.exit(f"{NAME}: run {name}: {part!r} is not set:KEY=VALUE")
            flags += ["--set", part[len("set:"):]]
        runs.append((label, variant, flags, int(n)))
    return runs


def env_int(name: str, default: int) -> int:
    return int(os.environ.get(name) or default)


def main(argv: list[str]) -> None:
    steps = int(argv[0]) if argv else 20000
    out = Path(argv[1] if len(argv) > 1 else "runs/ablation").resolve()
    extra = argv[2:] or ["--config", "configs/tiny.toml"]
    runs = parse_runs(os.environ.get("ABLATION_RUNS", DEFAULT_RUNS))
    episodes = env_int("ABLATION_EPISODES", 40)
    seeds = env_int("ABLATION_SEEDS", 2)
    curve_episodes = env_int("ABLATION_CURVE_EPISODES", episodes)
    curve_seeds = env_int("ABLATION_CURVE_SEEDS", 1)
    model_every = env_int("ABLATION_MODEL_EVERY", 20)
    work = Path(os.environ.get("ABLATION_WORK") or out / "work").resolve()
    pause = os.environ.get("ABLATION_PAUSE")
    force = os.environ.get("ABLATION_FORCE") == "1"
    (out / "curve").mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    mast = mast_binary(os.environ.get("ABLATION_MAST"), NAME)
    eval_args = ["--episodes", str(episodes), "--seeds", str(seeds), *CAMERA]
    curve_args = ["--episodes", str(curve_episodes), "--seeds", str(curve_seeds), *CAMERA]
    results = Results(out, ["label", "seed"])
    carry_scored_runs(results, out)

    # Baselines first: they are cheap, and they say at once whether the task
    # is the one intended (the oracle at 1.0, the goal follower low).
    if not (out / "baselines.eval.json").exists() or force:
        log("scoring the baselines and the oracle")
        run_logged([str(mast), "eval", "--agents", "goal-follower,random,oracle", *eval_args, *extra,
                    "--json", str(out / "baselines.eval.json")], out / "baselines.eval.txt")
    val_episodes(mast, out, work, extra, episodes * seeds)

    for s in range(max((n for *_, n in runs), default=0)):
        for label, variant, flags, n in runs:
            if s >= n:
                continue
            run = f"{label}-s{s}"
            if results.done(label=label, seed=s) and not force:
                log(f"{run} is done already ({out / run}.eval.json)")
                continue
            if pause and os.path.exists(pause):
                log(f"paused before {run} while {pause} exists")
                while os.path.exists(pause):
                    time.sleep(10)
            shutil.rmtree(work / run, ignore_errors=True)
            log(f"training {run} for {steps} steps")
            t0 = time.time()
            train(mast, ["--variant", variant, "--steps", str(steps), "--seed", str(s), *extra, *flags,
                         "--set", f"trainer.keep_models_every={model_every}"],
                  work / run, work / f"{run}.train.log")
            t1 = time.time()
            steps_tsv(work / run / "metrics.jsonl", out / f"{run}.steps.tsv")
            # Snapshots for the curve, while they are still here.
            for model in sorted((work / run / "models").glob("update-*.onnx")):
                scored = out / "curve" / f"{run}-{model.stem}.eval.json"
                if scored.exists():
                    continue
                log(f"scoring {run}-{model.stem} for the learning curve")
                run_logged([str(mast), "eval", "--model", str(model), "--agents", "model", *curve_args,
                            *extra, *flags, "--json", str(scored)], work / f"{run}-{model.stem}.eval.txt")
            latest = (work / run / "checkpoints" / "latest").read_text().strip()
            model = work / run / "checkpoints" / latest / "model.onnx"
            log(f"evaluating {run} ({model})")
            part = out / f"{run}.eval.json.part"
            run_logged([str(mast), "eval", "--model", str(model), "--agents", "model", *eval_args,
                        *extra, *flags, "--json", str(part)], out / f"{run}.eval.txt")
            if (work / run / "curves.png").exists():
                shutil.copy(work / run / "curves.png", out / f"{run}.curves.png")
            settings = " ".join(flags)
            meta = {"variant": variant, "seed": s, "steps": steps, "train_seconds": round(t1 - t0),
                    "scored_seconds": round(time.time() - t1), "settings": settings}
            (out / f"{run}.run.json").write_text(json.dumps(meta) + "\n")
            part.rename(out / f"{run}.eval.json")
            results.add(scored_row(out, label, s))
            log(f"{run}: val success {results.rows[-1]['success']:.3f}, SPL {results.rows[-1]['spl']:.3f}")
            # Redrawn as each run is scored, so a stopped ablation has its
            # table and curves up to the last run.
            write_table(results, out, steps, [r[0] for r in runs])
            write_curves(results, out, steps)

    write_table(results, out, steps, [r[0] for r in runs])
    write_curves(results, out, steps)


def scored_row(out: Path, label: str, seed: int) -> dict:
    """A run's results row, from its V-sS.eval.json and V-sS.run.json."""
    score = json.load(open(out / f"{label}-s{seed}.eval.json"))["rows"][0]
    meta_path = out / f"{label}-s{seed}.run.json"
    meta = json.load(open(meta_path)) if meta_path.exists() else {}
    return {"label": label, "seed": seed, "variant": meta.get("variant", label),
            "settings": meta.get("settings", ""), "steps": meta.get("steps"),
            "train_seconds": meta.get("train_seconds"), "scored_seconds": meta.get("scored_seconds"),
            "success": score["success"]["mean"], "spl": score["spl"]["mean"]}


def carry_scored_runs(results: Results, out: Path) -> None:
    """Rows for runs scored before results.jsonl existed (or whose row a
    hard stop lost between the score and the row): their eval.json is the
    record."""
    pattern = re.compile(r"(.+)-s(\d+)\.eval\.json")
    for f in sorted(os.listdir(out)):
        m = pattern.fullmatch(f)
        if m and not results.done(label=m.group(1), seed=int(m.group(2))):
            results.add(scored_row(out, m.group(1), int(m.group(2))))


def val_episodes(mast: Path, out: Path, work: Path, extra: list[str], count: int) -> None:
    """The val episodes every final model is scored on (dataset episodes 0 …
    count − 1: docs/evaluation.md, "Which episodes"), and the histogram of
    their geodesic distances."""
    path = out / "val-episodes.jsonl"
    if not path.exists():
        sim_args = []
        i = 0
        while i < len(extra):
            if extra[i] in ("--config", "--set") and i + 1 < len(extra):
                sim_args += extra[i:i + 2]
                i += 1
            i += 1
        run_logged([str(mast.parent / "mast-sim"), "episodes", "--split", "val", "--count", str(count),
                    *sim_args, "--out", str(path)], work / "val-episodes.log")
    plt = matplotlib()
    if plt is None:
        return
    eps = [json.loads(l) for l in open(path)]
    geo = [e["geodesic_distance"] for e in eps]
    ratio = [e["geodesic_distance"] / max(e["euclidean_distance"], 1e-6) for e in eps]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.hist(geo, bins=20, color="#4c72b0", edgecolor="white")
    ax.set_xlabel("geodesic distance start → goal (m)")
    ax.set_ylabel("val episodes")
    houses = len({e["house"] for e in eps})
    # Start and goal in different rooms of the floor plan (both inside one).
    placed = [e for e in eps if e.get("start_room") is not None and e.get("goal_room") is not None]
    apart = sum(e["start_room"] != e["goal_room"] for e in placed)
    rooms = f", goal in another room: {100 * apart / len(placed):.0f} %" if placed else ""
    ax.set_title(f"{len(eps)} val episodes in {houses} held-out houses\n"
                 f"median {statistics.median(geo):.1f} m, geodesic/euclidean median "
                 f"{statistics.median(ratio):.2f}{rooms}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "val-geodesic.png", dpi=110)
    plt.close(fig)


def steps_tsv(metrics: Path, dst: Path) -> None:
    with open(dst, "w") as f:
        f.write("update\tenv_steps\ttrain_success\ttrain_reward\n")
        for n, line in enumerate(open(metrics), 1):
            try:
                m = json.loads(line)
            except json.JSONDecodeError as e:
                sys.exit(f"{metrics}:{n}: not JSON ({e})")
            f.write(f"{m['update']}\t{m['env_steps']}\t{m.get('success', '')}\t{m.get('episode_reward', '')}\n")


def cell(values: list[float]) -> str:
    """mean ± sample std over training seeds, in %."""
    return mean_std(values, digits=0, scale=100)


def labels_in_order(results: Results, planned: list[str]) -> list[str]:
    """The planned runs, then the paper's variants, then any other run
    scored in OUT."""
    return list(dict.fromkeys([*planned, *PAPER, *(r["label"] for r in results.rows)]))


def write_table(results: Results, out: Path, steps: int, planned: list[str]) -> None:
    lines = [f"Trained {steps} env steps each, scored on the val episodes of "
             f"`baselines.eval.json`; SPL and Success in %, mean ± sample std over "
             f"training seeds (each seed's score is its mean over the evaluation seeds).", "",
             "| variant | training seeds | SPL | Success | paper SPL | paper Success | env-steps/s | hours |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for label in labels_in_order(results, planned):
        rs = sorted((r for r in results.rows if r["label"] == label), key=lambda r: r["seed"])
        if not rs:
            continue
        secs = [r["train_seconds"] for r in rs if r.get("train_seconds")]
        rate = f"{steps / statistics.mean(secs):.0f}" if secs else ""
        hours = f"{sum(secs) / 3600:.2f}" if secs else ""
        # A labelled run (a variant with settings of its own) has no paper row.
        p = [f"{x:.0f}" for x in PAPER[label]] if label in PAPER else ["", ""]
        lines.append(f"| {label} | {len(rs)} | {cell([r['spl'] for r in rs])} | "
                     f"{cell([r['success'] for r in rs])} | {p[0]} | {p[1]} | {rate} | {hours} |")
    for r in json.load(open(out / "baselines.eval.json"))["rows"]:
        lines.append(f"| {r['agent']} | | {100 * r['spl']['mean']:.0f} | {100 * r['success']['mean']:.0f} | | | | |")
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    print(table)


def write_curves(results: Results, out: Path, steps: int) -> None:
    """The learning curves: each scored snapshot at the env steps its update
    had learned from, and the final model at the end of each run."""
    def row(path):
        return json.load(open(path))["rows"][0]
    curves: dict = {}   # label -> update -> [(env_steps, success, spl) per seed]
    for r in results.rows:
        label, s = r["label"], r["seed"]
        steps_at = {}
        tsv = out / f"{label}-s{s}.steps.tsv"
        if tsv.exists():
            for line in tsv.read_text().splitlines()[1:]:
                u, e = line.split("\t")[:2]
                steps_at[int(u)] = int(e)
        pts = {}
        for f in glob.glob(f"{glob.escape(str(out))}/curve/{glob.escape(label)}-s{s}-update-*.eval.json"):
            pts[int(re.search(r"update-(\d+)", f).group(1))] = row(f)
        if steps_at:
            pts[max(steps_at)] = row(out / f"{label}-s{s}.eval.json")
        for u, p in pts.items():
            if u in steps_at:
                curves.setdefault(label, {}).setdefault(u, []).append(
                    (steps_at[u], p["success"]["mean"], p["spl"]["mean"]))
    if not curves:
        return
    head = "| update | env steps | " + " | ".join(f"{v} Success | {v} SPL" for v in curves) + " |"
    md = ["Learning curves: snapshots (and the final models) scored on the val episodes; "
          "% (mean ± std over training seeds).", "", head, "| --- " * (2 + 2 * len(curves)) + "|"]
    for u in sorted({u for c in curves.values() for u in c}):
        at = [p[0] for c in curves.values() for p in c.get(u, [])]
        cells = []
        for v in curves:
            p = curves[v].get(u)
            cells += [cell([x[1] for x in p]), cell([x[2] for x in p])] if p else ["", ""]
        md.append(f"| {u} | {round(statistics.mean(at))} | " + " | ".join(cells) + " |")
    (out / "curve.md").write_text("\n".join(md) + "\n")

    plt = matplotlib()
    if plt is None:
        log("no matplotlib here: curves.png not drawn")
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    base = {r["agent"]: r for r in json.load(open(out / "baselines.eval.json"))["rows"]}
    for ax, k, metric, title in [(axes[0], 1, "success", "val Success"), (axes[1], 2, "spl", "val SPL")]:
        for v, c in curves.items():
            us = sorted(c)
            x = [statistics.mean(p[0] for p in c[u]) for u in us]
            ys = [[p[k] for p in c[u]] for u in us]
            mean = [statistics.mean(y) for y in ys]
            n = max(len(y) for y in ys)
            (line,) = ax.plot(x, mean, marker="o", ms=3, label=f"{v} ({n} seed{'s' if n > 1 else ''})")
            if n > 1:
                ax.fill_between(x, [min(y) for y in ys], [max(y) for y in ys],
                                color=line.get_color(), alpha=0.15, lw=0)
        for agent, style in [("goal-follower", "--"), ("oracle", ":")]:
            if agent in base:
                ax.axhline(base[agent][metric]["mean"], color="grey", ls=style, lw=1, label=agent)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Val curves, {steps} env steps per run; line: mean over training seeds, band: their range")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    print(f"\nfigure: {out / 'curves.png'}")
