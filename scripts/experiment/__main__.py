"""The project's one experiment runner: sweeps, throughput rounds, the
ablation, scale-out and the cost model, each a plan of `mast` runs that
goes on where it stopped.

  python3 scripts/experiment KIND ARGS...      (or ./scripts/KIND ARGS...)
  KIND: sweep | throughput | ablation | scaling | cost-model

Every kind shares runner.py: one way to find or build `mast` (scripts/mast,
into $CARGO_TARGET_DIR or the checkout's target/), one results format
(OUT/results.jsonl, a JSON object per finished run; a run whose row is
there is not run again) and one way to run `mast train` and read its
closing figures. Paths are relative to the checkout's root, as the
scripts always had them. `python3 scripts/experiment KIND --help` (or no
arguments) prints a kind's usage; docs/experiments.md has the whole tool.
"""
import importlib
import os
import signal
import sys

KINDS = {"sweep": "sweep", "throughput": "throughput", "ablation": "ablation",
         "scaling": "scaling", "cost-model": "cost_model"}


def main() -> None:
    # Output piped into `head` ends quietly, as a command-line tool's should.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, here)
    if len(sys.argv) < 2 or sys.argv[1] not in KINDS:
        sys.exit(__doc__)
    module = importlib.import_module(KINDS[sys.argv[1]])
    args = sys.argv[2:]
    if args[:1] in (["--help"], ["-h"]):
        print(module.__doc__)
        return
    os.chdir(os.path.dirname(os.path.dirname(here)))
    module.main(args)


if __name__ == "__main__":
    main()
