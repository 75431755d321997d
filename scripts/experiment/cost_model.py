"""The cost model of a training run (docs/performance.md): what a run of
given settings costs in CPU-ms per env step, service by service, and the
env-steps/s that follows on a machine of `cores` cores.

  experiment cost-model measure OUT MAST [--steps N] [--only LABEL,...]
  experiment cost-model fit OUT            # table.md, fit.json, cost.png

`measure` trains each setting of the plan below with `mast train` (MAST: a
`mast` binary with its services beside it, copied aside so that a build
does not change what runs) on configs/tiny.toml and keeps one row per
setting in OUT/results.jsonl: env-steps/s, each service's CPU-ms per env
step and each core's busy share (the closing lines of `mast train`). A
setting whose row is there is not run again, so an interrupted measurement
goes on where it stopped. Run it on a quiet machine: everything else on
the cores shows in the figures.

`fit` fits, for each variant and service, CPU-ms per env step as
`a + b / envs` (a cost per env step, and one per batch that the envs
share: the policy's batched inference, the learner's per-minibatch
overhead) on the settings marked `fit`, and predicts the others:

  env-steps/s = 1000 · min(cores · busy / Σ_s ms_s,  1 / ms_trainer)

the cores kept `busy` (measured: the variant's fitted runs' mean) with the
learner on one core of its own at most (`trainer.threads = 1` on 2 cores).
It writes OUT/table.md (measured against predicted, with the error),
OUT/fit.json (the coefficients, which `mast plan` reads) and OUT/cost.png.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from runner import REPO, SERVICES, Results, RunFailed, log, mast_binary, train

NAME = "cost-model"
# The plan: (label, variant, preset, envs, role). `fit` settings fix the
# coefficients; `check` settings are predicted from them and measured, to
# say how far the formula can be trusted.
PLAN = [
    ("rgbd-e4", "rgbd", "cpu", 4, "fit"),
    ("rgbd-e16", "rgbd", "cpu", 16, "fit"),
    ("rgbd-e8", "rgbd", "cpu", 8, "check"),
    ("rgbd-occ-e4", "rgbd-occ", "cpu", 4, "fit"),
    ("rgbd-occ-e16", "rgbd-occ", "cpu", 16, "fit"),
    ("rgbd-occ-e8", "rgbd-occ", "cpu", 8, "check"),
    ("mast-e4", "mast", "cpu", 4, "fit"),
    ("mast-e16", "mast", "cpu", 16, "fit"),
    ("mast-e8", "mast", "cpu", 8, "check"),
    ("mast-paper-e4", "mast", "paper", 4, "measure"),
]


def measure(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = Results(out, ["label"])
    mast = mast_binary(args.mast, NAME)
    only = set(args.only.split(",")) if args.only else None
    plan = [p for p in PLAN if (only is None or p[0] in only) and not results.done(label=p[0])]
    for n, (label, variant, preset, envs, role) in enumerate(plan, 1):
        # The paper preset's rollout is 256 steps: two updates at least.
        steps = args.steps if preset == "cpu" else max(args.steps // 3, 2 * 256 * envs)
        run = out / label
        log(NAME, f"[{n}/{len(plan)}] {label}: {variant}, {preset} preset, {envs} envs, {steps} steps")
        try:
            row = train(mast, ["--variant", variant, "--preset", preset, "--envs", str(envs),
                               "--steps", str(steps), "--config", "configs/tiny.toml"],
                        run, Path(f"{run}.log"))
        except RunFailed as e:
            sys.exit(f"{NAME}: {label} failed: {e}")
        row.update(label=label, variant=variant, preset=preset, envs=envs, role=role,
                   seconds=round(row["secs"]))
        results.add(row)
        shutil.rmtree(run / "checkpoints", ignore_errors=True)


def fit_line(points):
    """a, b of y = a + b·x through two or more (x, y) by least squares."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    b = sum((x - mx) * (y - my) for x, y in points) / sxx if sxx > 0 else 0.0
    return my - b * mx, b


def predict(coef: dict, variant: str, envs: int, cores: int) -> dict:
    """Each service's CPU-ms per env step and the env-steps/s for `envs`."""
    fit = coef["variants"][variant]
    ms = {s: max(a + b / envs, 0.0) for s, (a, b) in fit["ms"].items()}
    total = sum(ms.values())
    rate = 1000 * min(cores * fit["busy"] / total, 1 / ms["trainer"])
    return {"ms": ms, "total": total, "env_steps_per_s": rate}


def fit(args) -> None:
    rows = Results(args.out, ["label"]).rows
    fitted = [r for r in rows if r["role"] == "fit"]
    coef = {"cores": args.cores, "variants": {},
            "formula": "ms_s = a + b / envs; env_steps_per_s = 1000 min(cores busy / sum ms, 1 / ms_trainer)"}
    for v in dict.fromkeys(r["variant"] for r in fitted):
        pts = [r for r in fitted if r["variant"] == v and r["preset"] == "cpu"]
        busy = [float(r["cores_busy"]) for r in pts if r["cores_busy"]]
        ms = {}
        for s in SERVICES:
            xy = [(1 / int(r["envs"]), float(r[f"ms_{s}"] or 0)) for r in pts]
            a, b = fit_line(xy)
            ms[s] = [round(a, 4), round(b, 4)]
        # How busy the pipeline keeps the cores is the variant's own (a
        # mapper in the chain leaves more idle), so it is fitted per variant.
        coef["variants"][v] = {"busy": round(sum(busy) / len(busy), 3) if busy else 1.0, "ms": ms}
    json.dump(coef, open(os.path.join(args.out, "fit.json"), "w"), indent=1)
    lines = ["| setting | role | envs | CPU-ms per env step: sim, mapper, policy, trainer, launcher | total | cores busy | env-steps/s | predicted | error |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        ms = ", ".join(f"{float(r[f'ms_{s}'] or 0):.2f}" for s in SERVICES)
        got = float(r["env_steps_per_s"])
        pred, err = "", ""
        if r["variant"] in coef["variants"] and r["preset"] == "cpu":
            p = predict(coef, r["variant"], int(r["envs"]), args.cores)["env_steps_per_s"]
            pred, err = f"{p:.0f}", f"{100 * (p - got) / got:+.0f} %"
        lines.append(f"| {r['label']} | {r['role']} | {r['envs']} | {ms} | {float(r['ms_total'] or 0):.2f} "
                     f"| {100 * float(r['cores_busy'] or 0):.0f} % | {got:.0f} | {pred} | {err} |")
    table = "\n".join(lines)
    open(os.path.join(args.out, "table.md"), "w").write(table + "\n")
    print(table)
    try:
        plot(rows, coef, args)
    except ImportError:
        print("cost-model: no matplotlib here; cost.png not drawn", file=sys.stderr)


def plot(rows, coef, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"rgbd": "tab:blue", "rgbd-occ": "tab:green", "mast": "tab:red"}
    for v, (c) in colours.items():
        mine = sorted((r for r in rows if r["variant"] == v and r["preset"] == "cpu"),
                      key=lambda r: int(r["envs"]))
        if not mine:
            continue
        e = [int(r["envs"]) for r in mine]
        ax1.plot(e, [float(r["ms_total"]) for r in mine], "o", color=c, label=f"{v} measured")
        ax2.plot(e, [float(r["env_steps_per_s"]) for r in mine], "o", color=c, label=f"{v} measured")
        if v in coef["variants"]:
            xs = list(range(2, 33))
            pr = [predict(coef, v, x, args.cores) for x in xs]
            ax1.plot(xs, [p["total"] for p in pr], "-", color=c, alpha=0.6, label=f"{v} fit")
            ax2.plot(xs, [p["env_steps_per_s"] for p in pr], "-", color=c, alpha=0.6, label=f"{v} fit")
    for ax, title in ((ax1, "CPU-ms per env step, all services"), (ax2, f"env-steps/s on {args.cores} cores")):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("envs")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "cost.png"), dpi=110)


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="experiment cost-model", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure")
    m.add_argument("out")
    m.add_argument("mast")
    m.add_argument("--steps", type=int, default=6144)
    m.add_argument("--only", help="comma-separated labels of the plan")
    f = sub.add_parser("fit")
    f.add_argument("out")
    f.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    args.out = os.path.abspath(args.out)
    os.chdir(REPO)
    {"measure": measure, "fit": fit}[args.cmd](args)
