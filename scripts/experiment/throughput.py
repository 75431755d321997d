"""End-to-end training throughput of builds against each other, in one
sitting: each labelled `mast` binary trains each variant with `mast train
--steps STEPS --config configs/tiny.toml`, in rounds that alternate the
labels (A B A B …), so that a slow spell of the machine falls on all of
them. Each run's row holds env-steps/s (the env steps learned from over
the trainer's seconds at its last update: the whole run, start-up
included) and the CPU-ms per env step of each service (`mast train`'s
closing lines). OUT/summary.md has the mean per label and variant and its
ratio to the first label.

  experiment throughput OUT STEPS "VARIANTS" ROUNDS LABEL=MAST[,KEY=VALUE…][,set:KEY=VALUE…] …
  experiment throughput runs/tp 20000 "mast rgbd" 2 \\
      main=/tmp/main-bin/mast new=target/release/mast \\
      passive=target/release/mast,OMP_WAIT_POLICY=PASSIVE

MAST is a `mast` binary with its services beside it (copy them aside so
that a build does not change what runs); KEY=VALUE pairs after it are set
in the run's environment, and set:KEY=VALUE pairs become that label's
`--set KEY=VALUE` flags (after `mast train`'s own, so they win; e.g.
set:trainer.threads=1). Extra `mast train` flags for every label:
THROUGHPUT_ARGS.
"""
from __future__ import annotations

import os
import shlex
import shutil
import statistics
import sys
from pathlib import Path

from runner import Results, log, mast_binary, train

NAME = "throughput"


def parse_label(spec: str):
    """LABEL=MAST[,KEY=VALUE…][,set:KEY=VALUE…] -> (label, mast, env, sets)."""
    label, _, rest = spec.partition("=")
    if not label or not rest:
        sys.exit(f"{NAME}: {spec!r} is not LABEL=MAST[,…]")
    mast, *parts = rest.split(",")
    env, flags = {}, []
    for part in parts:
        if part.startswith("set:"):
            flags += ["--set", part[len("set:"):]]
        elif "=" in part:
            k, _, v = part.partition("=")
            env[k] = v
        else:
            sys.exit(f"{NAME}: {part!r} in {spec!r} is neither KEY=VALUE nor set:KEY=VALUE")
    return label, mast_binary(mast, NAME), env, flags


def main(argv: list[str]) -> None:
    if len(argv) < 5:
        sys.exit(__doc__)
    out, steps, variants, rounds, *specs = argv
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    labels = [parse_label(s) for s in specs]
    extra = shlex.split(os.environ.get("THROUGHPUT_ARGS", ""))
    results = Results(out, ["label", "variant", "round"])
    for rnd in range(1, int(rounds) + 1):
        for variant in variants.split():
            for label, mast, env, flags in labels:
                if results.done(label=label, variant=variant, round=rnd):
                    continue
                run = out / f"{label}-{variant}-r{rnd}"
                shutil.rmtree(run, ignore_errors=True)
                log(NAME, f"round {rnd}, {variant}, {label}")
                row = train(mast, ["--variant", variant, "--steps", steps,
                                   "--config", "configs/tiny.toml", *flags, *extra],
                            run, Path(f"{run}.log"), env)
                row.update(label=label, variant=variant, round=rnd)
                results.add(row)
                log(NAME, f"{label} {variant}: {row['env_steps_per_s']} env-steps/s")
                shutil.rmtree(run / "checkpoints", ignore_errors=True)
    summary(results, out, [l[0] for l in labels])


def summary(results: Results, out: Path, labels: list[str]) -> None:
    rows = results.rows
    lines = [f"| variant | label | runs | env-steps/s (each) | mean | ratio to {labels[0]} |",
             "| --- | --- | --- | --- | --- | --- |"]
    for v in dict.fromkeys(r["variant"] for r in rows):
        base = None
        for label in labels:
            xs = [float(r["env_steps_per_s"]) for r in rows if r["variant"] == v and r["label"] == label]
            if not xs:
                continue
            m = statistics.mean(xs)
            base = base or m
            lines.append(f"| {v} | {label} | {len(xs)} | {', '.join(f'{x:.1f}' for x in xs)} "
                         f"| {m:.1f} | {m / base:.2f}× |")
    lines += ["", "CPU-ms per env step, per run:", ""]
    for r in rows:
        lines.append(f"- {r['variant']} {r['label']} round {r['round']}: {r.get('cpu_line', '')}")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
