"""Tests of the experiment runner against a stand-in `mast` (a shell
script that writes what `mast train` and `mast eval` write and logs every
call), so that the plan, the resumption and the results rows are checked
without training anything. Run by tests/experiment.rs, or:

  python3 -m unittest discover -s scripts/experiment -p 'test_*.py'
"""
import json
import os
import stat
import sys
import tempfile
import textwrap
import unittest
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import runner  # noqa: E402
import sweep  # noqa: E402
import throughput  # noqa: E402

CLOSING = ("mast train: CPU-ms per env step: sim 1.96, mapper 0.29, policy 1.39, trainer 4.92, "
           "launcher 0.44 | total 9.01 (launcher = the router and this console; /proc, over 6144 env steps)\n"
           "mast train: cores busy 70 % 79 % (/proc/stat: every process on the machine) | learner idle 17 % "
           "of the run (waiting for a rollout), a complete rollout waiting for the learner 0 %\n")

FAKE_MAST = textwrap.dedent("""\
    #!/usr/bin/env python3
    # A stand-in for `mast train` / `mast eval`: logs its call, writes what they write.
    import json, os, sys
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "calls.jsonl"), "a") as f:
        f.write(json.dumps({"argv": sys.argv[1:], "env": os.environ.get("FAKE_ENV")}) + "\\n")
    args = sys.argv[1:]
    def value(flag):
        return args[args.index(flag) + 1] if flag in args else None
    if os.environ.get("FAKE_FAIL") and args[0] == "train":
        print("the trainer fell over", file=sys.stderr)
        sys.exit(3)
    if args[0] == "train":
        out = value("--out")
        os.makedirs(out, exist_ok=True)
        steps = int(value("--steps"))
        with open(os.path.join(out, "metrics.jsonl"), "w") as f:
            f.write(json.dumps({"update": 1, "env_steps": steps // 2, "seconds": 1.0, "success": 0.1}) + "\\n")
            f.write(json.dumps({"update": 2, "env_steps": steps, "seconds": 4.0, "success": 0.25}) + "\\n")
        print("evaluate: " + sys.argv[0] + " eval --model " + out + "/model.onnx --config configs/tiny.toml")
        sys.stdout.write(CLOSING)
    elif args[0] == "eval":
        seed = sum(map(ord, value("--model") or "")) % 7
        json.dump({"rows": [{"agent": "model", "success": {"mean": seed / 10}, "spl": {"mean": seed / 20}}]},
                  open(value("--json"), "w"))
    """).replace("CLOSING", repr(CLOSING))


def fake_mast(directory: Path) -> Path:
    for name in ("mast", "mast-sim", "mast-mapper", "mast-policy", "mast-trainer"):
        p = directory / name
        p.write_text(FAKE_MAST if name == "mast" else "#!/bin/sh\nexit 0\n")
        p.chmod(p.stat().st_mode | stat.S_IXUSR)
    return directory / "mast"


def calls(directory: Path) -> list[dict]:
    path = directory / "calls.jsonl"
    return [json.loads(l) for l in path.read_text().splitlines()] if path.exists() else []


class RunnerTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self.tmp.name)
        (self.dir / "bin").mkdir()
        self.mast = fake_mast(self.dir / "bin")

    def tearDown(self):
        self.tmp.cleanup()

    def test_closing_figures_are_read_from_mast_trains_lines(self):
        f = runner.closing_figures(CLOSING)
        self.assertEqual(f["ms_trainer"], 4.92)
        self.assertEqual(f["ms_total"], 9.01)
        self.assertAlmostEqual(f["cores_busy"], 0.745)
        self.assertAlmostEqual(f["learner_idle"], 0.17)
        self.assertTrue(f["cpu_line"].startswith("sim 1.96, mapper 0.29"))
        self.assertEqual(runner.closing_figures("no closing lines"), {})

    def test_train_returns_the_runs_figures(self):
        row = runner.train(self.mast, ["--steps", "800"], self.dir / "run", self.dir / "run.log")
        self.assertEqual(row["env_steps"], 800)
        self.assertEqual(row["env_steps_per_s"], 200.0)
        self.assertEqual(row["train_success"], 0.25)
        self.assertEqual(row["ms_sim"], 1.96)
        self.assertIn("eval --model", row["evaluate"])

    def test_a_failed_run_names_its_log_and_writes_no_row(self):
        os.environ["FAKE_FAIL"] = "1"
        try:
            with self.assertRaises(runner.RunFailed) as e:
                runner.train(self.mast, ["--steps", "8"], self.dir / "run", self.dir / "run.log")
        finally:
            del os.environ["FAKE_FAIL"]
        self.assertIn(str(self.dir / "run.log"), str(e.exception))
        self.assertIn("the trainer fell over", str(e.exception))

    def test_results_resume_and_skip_a_torn_last_line(self):
        r = runner.Results(self.dir, ["label", "round"])
        r.add({"label": "a", "round": 1, "x": 2.5})
        with open(self.dir / runner.RESULTS_FILE, "a") as f:
            f.write('{"label": "b", "rou')      # a hard stop mid-write
        again = runner.Results(self.dir, ["label", "round"])
        self.assertTrue(again.done(label="a", round=1))
        self.assertFalse(again.done(label="b", round=1))
        self.assertFalse(again.done(label="a", round=2))
        with self.assertRaises(ValueError):
            again.add({"label": "c"})
        again.add({"label": "b", "round": 1})
        self.assertTrue(runner.Results(self.dir, ["label", "round"]).done(label="b", round=1))

    def test_a_legacy_results_tsv_is_carried_over(self):
        (self.dir / runner.LEGACY_RESULTS_FILE).write_text(
            "label\tvariant\tround\tenv_steps_per_s\n"
            "main\tmast\t1\t217.9\n")
        r = runner.Results(self.dir, ["label", "variant", "round"])
        self.assertTrue(r.done(label="main", variant="mast", round=1))
        self.assertEqual(r.rows[0]["env_steps_per_s"], 217.9)
        self.assertTrue((self.dir / runner.RESULTS_FILE).exists())

    def test_a_mast_without_its_services_is_refused(self):
        (self.dir / "bin" / "mast-policy").unlink()
        with self.assertRaises(SystemExit) as e:
            runner.mast_binary(str(self.mast), "test")
        self.assertIn("mast-policy", str(e.exception))


class ExperimentTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self.tmp.name)
        (self.dir / "bin").mkdir()
        self.mast = fake_mast(self.dir / "bin")
        os.environ.pop("THROUGHPUT_ARGS", None)

    def tearDown(self):
        self.tmp.cleanup()

    def test_throughput_alternates_labels_and_goes_on_where_it_stopped(self):
        out = self.dir / "tp"
        specs = [f"a={self.mast}", f"b={self.mast},FAKE_ENV=x,set:trainer.threads=1"]
        throughput.main([str(out), "800", "mast rgbd", "2", *specs])
        made = calls(self.dir / "bin")
        order = [(c["argv"][c["argv"].index("--variant") + 1], c["env"]) for c in made]
        self.assertEqual(order, [("mast", None), ("mast", "x"), ("rgbd", None), ("rgbd", "x")] * 2)
        self.assertTrue(all("--set" not in c["argv"] for c in made if c["env"] is None))
        self.assertTrue(all("trainer.threads=1" in c["argv"] for c in made if c["env"] == "x"))
        rows = [json.loads(l) for l in (out / runner.RESULTS_FILE).read_text().splitlines()]
        self.assertEqual(len(rows), 8)
        self.assertEqual({r["env_steps_per_s"] for r in rows}, {200.0})
        self.assertIn("| mast | b | 2 | 200.0, 200.0 | 200.0 | 1.00× |", (out / "summary.md").read_text())
        # Again: every run is done. Without one row: only that run.
        throughput.main([str(out), "800", "mast rgbd", "2", *specs])
        self.assertEqual(len(calls(self.dir / "bin")), 8)
        lines = (out / runner.RESULTS_FILE).read_text().splitlines()
        (out / runner.RESULTS_FILE).write_text("\n".join(lines[:5]) + "\n")
        throughput.main([str(out), "800", "mast rgbd", "2", *specs])
        again = calls(self.dir / "bin")[8:]
        self.assertEqual(len(again), 3)
        self.assertEqual(len((out / runner.RESULTS_FILE).read_text().splitlines()), 8)

    def test_sweep_scores_each_run_as_the_readme_says(self):
        out = self.dir / "sweep"
        os.environ["SWEEP_MAST"] = str(self.mast)
        try:
            sweep.main(["rgbd", "600", "0 1", str(out), "base=", "lr=ppo.learning_rate=0.001"])
        finally:
            del os.environ["SWEEP_MAST"]
        made = calls(self.dir / "bin")
        evals = [c["argv"] for c in made if c["argv"][0] == "eval"]
        self.assertEqual(len(evals), 4)
        self.assertTrue(all(a[-6:-2] == ["--episodes", "20", "--seeds", "2"] for a in evals))
        trains = [c["argv"] for c in made if c["argv"][0] == "train"]
        self.assertEqual(sum("ppo.learning_rate=0.001" in a for a in trains), 2)
        rows = [json.loads(l) for l in (out / runner.RESULTS_FILE).read_text().splitlines()]
        self.assertEqual([(r["name"], r["seed"]) for r in rows], [("base", 0), ("base", 1), ("lr", 0), ("lr", 1)])
        summary = (out / "summary.md").read_text()
        self.assertIn("| lr | `ppo.learning_rate=0.001` | 2 |", summary)


if __name__ == "__main__":
    unittest.main()
