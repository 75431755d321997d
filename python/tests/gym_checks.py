#!/usr/bin/env python3
"""The checks tests/gym_env.rs runs on mast_gym against the real services:
Gymnasium's env checker, seeded reproduction, the vector env's autoreset,
the final step's metrics, maps, joining a running system, and the errors.

  MAST_BIN_DIR=target/release PYTHONPATH=python .venv/bin/python python/tests/gym_checks.py [NAME...]

Each check prints `ok NAME` or the failure; the exit status is the number
of failed checks. Timeouts are liveness guards only: nothing here asserts
on wall-clock time.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import mast_gym
from mast_gym.services import Child, find_binary, free_port

REPO = Path(__file__).resolve().parents[2]
CONFIG = str(REPO / "configs" / "tiny.toml")
SMALL = {"sim.camera.width": 64, "sim.camera.height": 64}
TIMEOUT = 60.0  # liveness guard for every wait
TINY_MAX_STEPS = 60  # configs/tiny.toml: sim.task.max_steps
TINY_TURN_DEG = 30.0  # configs/tiny.toml: sim.task.turn_deg


def make(**kw: Any) -> gym.Env:
    kw = {"config": CONFIG, "settings": SMALL, "timeout": TIMEOUT, **kw}
    return gym.make("mast/PointNav-v1", **kw)


def follow(pointgoal: np.ndarray, turn_deg: float = TINY_TURN_DEG) -> int:
    """The goal follower: STOP within 0.2 m, turn towards the goal, walk."""
    d, a = float(pointgoal[0]), float(pointgoal[1])
    if d < 0.2:
        return mast_gym.STOP
    half = math.radians(turn_deg) / 2
    return mast_gym.TURN_LEFT if a > half else mast_gym.TURN_RIGHT if a < -half else mast_gym.MOVE_FORWARD


def same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def check_errors() -> None:
    try:
        gym.make("mast/PointNav-v1", bin_dir="/nonexistent")
        raise AssertionError("no BinaryNotFoundError")
    except mast_gym.BinaryNotFoundError as e:
        assert "mast" in str(e) and "/nonexistent" in str(e), e
    try:
        gym.make("mast/PointNav-v1", connect=f"tcp/127.0.0.1:{free_port()}", timeout=2)
        raise AssertionError("no SimNotAnsweringError")
    except mast_gym.SimNotAnsweringError as e:
        assert isinstance(e, TimeoutError), e
    try:
        make(settings={**SMALL, "sim.houses": 0})  # refused by the sim's config check
        raise AssertionError("a sim that cannot start went unnoticed")
    except mast_gym.ServiceExitedError as e:
        assert "sim" in str(e), e
    env = make()
    try:
        env.reset(seed=0)
        for bad in (4, -1, 1.5, "forward", None):
            try:
                env.step(bad)
                raise AssertionError(f"action {bad!r} accepted")
            except mast_gym.InvalidActionError as e:
                assert isinstance(e, ValueError), e
        env.step(mast_gym.MOVE_FORWARD)  # still usable afterwards
    finally:
        env.close()


def check_gymnasium_env_checker() -> None:
    env = make()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        for w in caught:
            print(f"  check_env warned: {w.message}")
    finally:
        env.close()


def episode(env: gym.Env, seed: int, actions: list[int]) -> tuple[list[dict[str, np.ndarray]], list[float]]:
    obs, _ = env.reset(seed=seed)
    seen, rewards = [obs], []
    for a in actions:
        obs, r, terminated, truncated, _ = env.step(a)
        seen.append(obs)
        rewards.append(r)
        if terminated or truncated:
            break
    return seen, rewards


def check_seeded_episode_reproduces() -> None:
    actions = [2, 1, 1, 3, 1, 1, 2, 1, 1, 3, 3, 1, 1, 1]
    env = make()
    try:
        obs_a, rew_a = episode(env, 7, actions)
        env.reset()  # another episode in between
        obs_b, rew_b = episode(env, 7, actions)
        other, _ = env.reset(seed=8)
    finally:
        env.close()
    fresh = make()  # new processes, same seed
    try:
        obs_c, rew_c = episode(fresh, 7, actions)
    finally:
        fresh.close()
    assert len(obs_a) > 5, f"the episode ended after {len(obs_a) - 1} steps"
    for name, (o, r) in {"same env": (obs_b, rew_b), "a new env": (obs_c, rew_c)}.items():
        assert len(o) == len(obs_a) and all(same(x, y) for x, y in zip(obs_a, o)), f"{name}: observations differ"
        assert r == rew_a, f"{name}: rewards {r} != {rew_a}"
    assert not same(other, obs_a[0]), "seeds 7 and 8 start alike"
    assert not same(obs_a[0], obs_a[-1]), "the actions changed nothing"


def check_vector_env() -> None:
    n = 3
    single = make()
    envs = gym.make_vec("mast/PointNav-v1", num_envs=n, config=CONFIG, settings=SMALL, timeout=TIMEOUT)
    try:
        assert isinstance(envs.unwrapped, gym.vector.VectorEnv)
        assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
        obs, info = envs.reset(seed=5)
        assert obs in envs.observation_space
        # Sub-env i starts where a single env reset with seed 5 + i does.
        for i in range(n):
            o, _ = single.reset(seed=5 + i)
            assert same(o, {k: v[i] for k, v in obs.items()}), f"sub-env {i} != single env seed {5 + i}"
        index = info["episode"]["index"].copy()
        step = np.zeros(n, dtype=int)
        ended = np.zeros(n, dtype=np.bool_)
        restarted = np.zeros(n, dtype=np.int64)
        successes = 0
        for _ in range(6 * TINY_MAX_STEPS):
            actions = np.array([follow(g) for g in obs["pointgoal"]])
            obs, rewards, terminated, truncated, info = envs.step(actions)
            assert obs in envs.observation_space
            done = terminated | truncated
            for i in range(n):
                if ended[i]:  # the autoreset step: the next episode's start
                    assert info["step"][i] == 0 and rewards[i] == 0.0 and not done[i], f"env {i}: {info}"
                    assert info["episode"]["index"][i] == index[i] + n, f"env {i}: episode {info['episode']}"
                    index[i] = info["episode"]["index"][i]
                    restarted[i] += 1
                    step[i] = 0
                else:
                    step[i] += 1
                    assert info["step"][i] == step[i], f"env {i} at step {info['step'][i]}, expected {step[i]}"
            assert np.array_equal(info.get("_metrics", np.zeros(n, bool)), done), "metrics exactly at the ends"
            for i in np.flatnonzero(done):
                m = info["metrics"]
                assert m["steps"][i] == step[i], f"env {i}: metrics.steps {m['steps'][i]} after {step[i]}"
                if truncated[i]:
                    assert m["steps"][i] == TINY_MAX_STEPS and not m["success"][i], f"env {i}: {m}"
                successes += int(m["success"][i])
            ended = done
            if (restarted >= 1).all() and not ended.any():
                break
        assert (restarted >= 1).all(), f"autoresets per env: {restarted}"
        assert successes >= 1, "the goal follower never succeeded on the tiny task"
    finally:
        envs.close()
        single.close()


def check_goal_follower_metrics() -> None:
    env = make()
    try:
        obs, _ = env.reset(seed=0)
        results = []
        steps = 0
        while len(results) < 8:
            action = follow(obs["pointgoal"])
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            assert steps <= TINY_MAX_STEPS
            if not (terminated or truncated):
                assert "metrics" not in info
                continue
            m = info["metrics"]
            assert set(m) >= {"success", "spl", "soft_spl", "distance_to_goal", "geodesic_distance",
                              "path_length", "steps", "collisions"}, m
            assert m["steps"] == steps, (m, steps)
            assert terminated == (action == mast_gym.STOP) and truncated == (not terminated)
            if m["success"]:
                assert terminated and info["reward_terms"]["success"] > 0 and m["spl"] > 0, info
            results.append(m)
            obs, _ = env.reset()
            steps = 0
        assert any(m["success"] for m in results), results
    finally:
        env.close()


def check_maps() -> None:
    env = make(maps=True)
    try:
        space = env.observation_space
        assert space["semantic_map"].shape[-1] == 42 and space["occupancy_map"].shape == space["semantic_map"].shape[:2]
        obs, _ = env.reset(seed=1)
        assert obs in space
        for _ in range(4):
            obs, *_ = env.step(mast_gym.MOVE_FORWARD)
            assert obs in space
        assert (obs["occupancy_map"] == 1).any(), "no free cell mapped"
        assert obs["semantic_map"][..., 2].any(), "no floor (class 2) mapped"
    finally:
        env.close()


def check_join_running_system() -> None:
    router = f"tcp/127.0.0.1:{free_port()}"
    ns = f"gymjoin{os.getpid()}"
    with tempfile.TemporaryDirectory() as logs:
        up = Child(
            "mast up",
            [str(find_binary("mast")), "up", "--without", "policy", "--router", router, "--namespace", ns,
             "--config", CONFIG, "--set", "sim.num_envs=2",
             "--set", "sim.camera.width=64", "--set", "sim.camera.height=64"],
            Path(logs) / "up.log",
        )
        try:
            deadline = time.monotonic() + TIMEOUT
            while True:  # the router comes up in a moment
                try:
                    envs = gym.make_vec("mast/PointNav-v1", num_envs=2, connect=router, namespace=ns, maps=True,
                                        timeout=TIMEOUT)
                    break
                except mast_gym.SimNotAnsweringError:
                    up.check()
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.5)
            try:
                obs, info = envs.reset()
                assert obs["rgb"].shape == (2, 64, 64, 3) and obs["semantic_map"].shape[0] == 2
                for _ in range(10):
                    obs, *_ = envs.step([follow(g) for g in obs["pointgoal"]])
                    assert obs in envs.observation_space
            finally:
                envs.close()
            up.check()  # joining and leaving left the system running
        finally:
            up.stop()


def check_reward_sums_every_term() -> None:
    """The reward is the f32 sum of every term the message carries, in its
    order (RewardTerms::total's): a term the sim adds counts at once."""
    from mast_gym.protocol import Observation

    def obs(terms: dict[str, float]) -> Observation:
        return Observation(header={}, episode={}, rgb=np.zeros(1), depth=np.zeros(1),
                           semantic=np.zeros(1), camera={}, goal={}, reward_terms=terms,
                           collided=False, done=False, metrics=None)

    terms = {"progress": 0.1, "slack": -0.01, "success": 2.5, "collision": -1e-4}
    want = np.float32(np.float32(np.float32(np.float32(0.1) + np.float32(-0.01))
                                 + np.float32(2.5)) + np.float32(-1e-4))
    assert obs(terms).reward() == float(want), (obs(terms).reward(), float(want))
    extra = dict(terms, energy=-0.25)
    assert obs(extra).reward() == float(np.float32(want + np.float32(-0.25))), obs(extra).reward()


CHECKS: dict[str, Callable[[], None]] = {
    "reward_sums_every_term": check_reward_sums_every_term,
    "errors": check_errors,
    "check_env": check_gymnasium_env_checker,
    "seeded_episode_reproduces": check_seeded_episode_reproduces,
    "vector_env": check_vector_env,
    "goal_follower_metrics": check_goal_follower_metrics,
    "maps": check_maps,
    "join_running_system": check_join_running_system,
}


def main(names: list[str]) -> int:
    failed = 0
    for name in names or list(CHECKS):
        start = time.monotonic()
        try:
            CHECKS[name]()
            print(f"ok {name} ({time.monotonic() - start:.1f} s)", flush=True)
        except Exception:
            failed += 1
            print(f"FAILED {name}:\n{traceback.format_exc()}", flush=True)
    print(f"{len(names or CHECKS) - failed} passed, {failed} failed", flush=True)
    return failed


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
