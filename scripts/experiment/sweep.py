"""A short hyperparameter sweep on the README's runs (docs/trainer.md has
the sweep that chose the defaults): each named setting is trained with
`mast train` on the tiny task for each seed, and its final model scored as
the README says (`mast eval --episodes 20 --seeds 2`, from the evaluate
line `mast train` prints). OUT/summary.md: mean ± std over seeds per
setting.

  experiment sweep VARIANT STEPS "SEEDS" OUT NAME=SETTINGS [NAME=SETTINGS ...]
  experiment sweep mast 20000 "0 1 2" runs/sweep/mast base= \\
      exp0.1="trainer.exploration_coef=0.1" \\
      exp0.1-const="trainer.exploration_coef=0.1 ppo.lr_decay=false"

SETTINGS is a space-separated list of KEY=VALUE passed as --set.
SWEEP_ROUTER is the router endpoint of its runs (default
tcp/127.0.0.1:7460, so that a sweep runs beside `mast up` or a soak).
SWEEP_MAST runs that `mast` binary instead of building.
"""
from __future__ import annotations

import json
import os
import shlex
import statistics
import sys
from pathlib import Path

from runner import Results, log, mast_binary, mean_std, run_logged, sets, train

NAME = "sweep"


def main(argv: list[str]) -> None:
    if len(argv) < 5:
        sys.exit(__doc__)
    variant, steps, seeds, out, *specs = argv
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    mast = mast_binary(os.environ.get("SWEEP_MAST"), NAME)
    router = os.environ.get("SWEEP_ROUTER", "tcp/127.0.0.1:7460")
    results = Results(out, ["name", "seed"])
    for spec in specs:
        name, _, settings = spec.partition("=")
        for seed in seeds.split():
            if results.done(name=name, seed=int(seed)):
                log(NAME, f"{name} seed {seed} done already")
                continue
            run = out / f"{name}-s{seed}"
            log(NAME, f"{variant} {name} seed {seed} ({settings})")
            row = train(mast, ["--variant", variant, "--steps", steps, "--seed", seed,
                               "--config", "configs/tiny.toml", "--namespace", f"sweep/{name}",
                               "--router", router, *sets(settings.split())],
                        run, Path(f"{run}.train.log"))
            # The evaluate line as printed, plus the README's episodes and seeds.
            if not row["evaluate"]:
                sys.exit(f"{NAME}: no evaluate line in {run}.train.log")
            run_logged([*shlex.split(row["evaluate"]), "--episodes", "20", "--seeds", "2",
                        "--json", f"{run}.eval.json"], Path(f"{run}.eval.txt"))
            score = json.load(open(f"{run}.eval.json"))["rows"][0]
            row.update(name=name, seed=int(seed), settings=settings, variant=variant,
                       success=round(score["success"]["mean"], 4), spl=round(score["spl"]["mean"], 4))
            results.add(row)
            log(NAME, f"{name} seed {seed}: val success {row['success']:.2f}, SPL {row['spl']:.2f}")
    summary(results, out, variant, steps)


def summary(results: Results, out: Path, variant: str, steps: str) -> None:
    by: dict = {}
    for r in results.rows:
        by.setdefault((r["name"], r["settings"]), []).append(r)
    lines = [f"{variant}, {steps} env steps on the tiny task; val success and SPL from "
             "`mast eval --episodes 20 --seeds 2`, mean ± std over training seeds.", "",
             "| setting | --set | seeds | val success | val SPL | env-steps/s |",
             "| --- | --- | ---: | --- | --- | ---: |"]
    for (name, settings), rs in by.items():
        rate = statistics.mean(float(r["env_steps_per_s"]) for r in rs)
        lines.append(f"| {name} | `{settings}` | {len(rs)} | {mean_std([r['success'] for r in rs])} "
                     f"| {mean_std([r['spl'] for r in rs])} | {rate:.0f} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
