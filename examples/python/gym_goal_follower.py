#!/usr/bin/env python3
"""The goal follower through the Gymnasium environment (mast_gym), and its
steps/s through Python against the Rust policy's loop.

The agent is the Rust policy's `goal-follower` (services/policy/src/agent.rs):
STOP within 0.2 m of the goal, else turn towards the goal's bearing when it
is more than half a turn off, else MOVE_FORWARD. With `--turn-deg 10` (the
default, the angle the Rust baseline assumes) it takes the same actions as
the Rust one, so both play the same episodes step for step; `--turn-deg 30`
matches configs/tiny.toml's turns and succeeds far more often.

  cargo build --release --workspace            # mast, mast-sim, mast-mapper, mast-policy
  ./scripts/python-env                         # .venv with eclipse-zenoh, cbor2, gymnasium
  .venv/bin/python examples/python/gym_goal_follower.py --compare   # --num-envs 4: the vector env

(mast_gym comes from python/ next to this file unless it is installed.)

steps/s is measured over the episodes after the first: the steps of
episodes 2..N over the time from the first episode's end to the last's,
for Python (this process, through gymnasium) and, with `--compare`, for
the Rust loop: the same router and sim with `mast-policy` (`policy.agent =
"goal-follower"`) in this process's place, timed from the sim's episode
ends on the bus; one after the other.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "python"))
import mast_gym  # noqa: E402  (registers mast/PointNav-v1)
from mast_gym.services import find_binary, set_flags  # noqa: E402

STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/tiny.toml", help="services' config (default %(default)s)")
    p.add_argument("--size", type=int, default=64, help="camera width and height, pixels (default %(default)s)")
    p.add_argument("--episodes", type=int, default=20, help="episodes to play (default %(default)s)")
    p.add_argument("--num-envs", type=int, default=1, help="envs of the sim; >1: the vector env (default 1)")
    p.add_argument("--turn-deg", type=float, default=10.0, help="the follower's turn angle (default %(default)s)")
    p.add_argument("--success-distance", type=float, default=0.2, help="STOP within this distance, m")
    p.add_argument("--maps", action="store_true", help="also run the mapper and take its maps")
    p.add_argument("--seed", type=int, default=0, help="reset seed: the sim's episode offset (default 0)")
    p.add_argument("--connect", default=None, help="join this running system's sim instead of starting one")
    p.add_argument("--namespace", default="mast", help="the joined system's namespace (default %(default)s)")
    p.add_argument("--compare", action="store_true", help="then run the Rust policy's loop on the same settings")
    p.add_argument("--timeout", type=float, default=60.0, help="liveness guard, s")
    return p.parse_args()


def follow(pointgoal: np.ndarray, turn_deg: float, success_distance: float) -> int:
    """The goal follower's action for one (distance, angle) reading."""
    distance, angle = float(pointgoal[0]), float(pointgoal[1])
    if distance < success_distance:
        return STOP
    half = math.radians(turn_deg) / 2
    if angle > half:
        return LEFT
    if angle < -half:
        return RIGHT
    return FORWARD


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    return {"sim.camera.width": args.size, "sim.camera.height": args.size}


def steps_per_second(ends: list[tuple[float, int]]) -> float:
    """Steps of episodes 2..N over the time from the first end to the last."""
    if len(ends) < 2 or ends[-1][0] <= ends[0][0]:
        return float("nan")
    return sum(s for _, s in ends[1:]) / (ends[-1][0] - ends[0][0])


def run_python(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[tuple[float, int]]]:
    """Plays `args.episodes` episodes; returns their metrics and (time, steps) per end."""
    kw: dict[str, Any] = dict(maps=args.maps, timeout=args.timeout)
    if args.connect:
        kw.update(connect=args.connect, namespace=args.namespace)
    else:
        kw.update(config=args.config, settings=settings_of(args))
    seed = None if args.connect else args.seed  # a joined sim's schedule is its own
    metrics: list[dict[str, Any]] = []
    ends: list[tuple[float, int]] = []
    if args.num_envs == 1:
        env = gym.make("mast/PointNav-v1", **kw)
        try:
            obs, _ = env.reset(seed=seed)
            while len(metrics) < args.episodes:
                obs, _, terminated, truncated, info = env.step(follow(obs["pointgoal"], args.turn_deg, args.success_distance))
                if terminated or truncated:
                    metrics.append(info["metrics"])
                    ends.append((time.monotonic(), info["metrics"]["steps"]))
                    obs, _ = env.reset()
        finally:
            env.close()
    else:
        envs = gym.make_vec("mast/PointNav-v1", num_envs=args.num_envs, **kw)
        try:
            obs, _ = envs.reset(seed=seed)
            while len(metrics) < args.episodes:
                actions = [follow(g, args.turn_deg, args.success_distance) for g in obs["pointgoal"]]
                obs, _, _, _, info = envs.step(actions)
                now = time.monotonic()
                for i in np.flatnonzero(info.get("_metrics", [])):
                    m = {k: v[i].item() for k, v in info["metrics"].items() if not k.startswith("_")}
                    metrics.append(m)
                    ends.append((now, m["steps"]))
        finally:
            envs.close()
    return metrics[: args.episodes], ends[: args.episodes]


def run_rust(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[tuple[float, int]]]:
    """The Rust policy's loop on the same settings: `mast-policy` with
    `policy.agent = "goal-follower"` next to the same router and sim the
    Python env starts (mast_gym's LocalSystem), the sim's episode ends
    timed by a Zenoh subscriber declared before the sim starts."""
    import cbor2
    import zenoh

    from mast_gym.services import Child, LocalSystem

    settings = {**settings_of(args), "policy.agent": "goal-follower"}
    system = LocalSystem(num_envs=args.num_envs, maps=args.maps, config=args.config, settings=settings,
                         timeout=args.timeout)
    metrics: list[dict[str, Any]] = []
    ends: list[tuple[float, int]] = []
    done = threading.Event()

    def on_end(sample: zenoh.Sample) -> None:
        m = cbor2.loads(sample.payload.to_bytes())["metrics"]
        ends.append((time.monotonic(), int(m["steps"])))
        metrics.append(m)
        if len(metrics) >= args.episodes:
            done.set()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{system.endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    sub = session.declare_subscriber(f"{system.namespace}/sim/*/episode", on_end)
    run_id = "rust-goal-follower"
    policy = Child(
        "policy",
        [str(find_binary("mast-policy")), "--connect", system.endpoint, "--namespace", system.namespace,
         "--run-id", run_id, "--config", args.config, *set_flags(settings)],
        system.log_dir / "policy.log",
    )
    try:
        system.start(args.seed, run_id)
        deadline = time.monotonic() + args.timeout + 10 * args.episodes
        while not done.wait(0.2):
            policy.check()
            system.check()
            if time.monotonic() > deadline:
                raise TimeoutError(f"{len(metrics)} of {args.episodes} episodes within the time limit")
    finally:
        policy.stop()
        sub.undeclare()
        session.close()
        system.close()
    return metrics[: args.episodes], ends[: args.episodes]


def report(name: str, metrics: list[dict[str, Any]], ends: list[tuple[float, int]]) -> float:
    n = len(metrics)
    success = sum(bool(m["success"]) for m in metrics) / max(n, 1)
    spl = sum(float(m["spl"]) for m in metrics) / max(n, 1)
    rate = steps_per_second(ends)
    print(f"{name}: {n} episodes, success {success:.3f}, SPL {spl:.3f}, "
          f"{sum(int(m['steps']) for m in metrics)} steps, {rate:.0f} steps/s", flush=True)
    return rate


def main() -> int:
    args = parse_args()
    if args.compare and args.connect:
        print("--compare starts its own systems: leave out --connect", file=sys.stderr)
        return 2
    if args.compare and args.turn_deg != 10.0:
        print("note: the Rust goal follower decides as --turn-deg 10 does: the two runs take different actions",
              flush=True)
    py = report(f"python (gymnasium, {args.num_envs} env{'s' if args.num_envs > 1 else ''})", *run_python(args))
    if args.compare:
        rust = report(f"rust   (mast-policy goal-follower, {args.num_envs} env{'s' if args.num_envs > 1 else ''})",
                      *run_rust(args))
        print(f"python / rust steps/s: {py / rust:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
