#!/usr/bin/env python3
"""A MaAST agent in Python, written from docs/protocol.md alone.

It stands in for the policy: it subscribes to every env's observations
(`{ns}/sim/*/obs`), answers each non-final one with a `mast.Action` on
`{ns}/policy/{env}/action` that repeats the observation's header, and
prints every finished episode (`{ns}/sim/*/episode`).

  pip install eclipse-zenoh==1.10.2 cbor2
  mast up --without policy &                 # the router, sim and mapper
  python3 random_agent.py --episodes 20      # this agent in the policy's place

Agents: `goal` (default; turn towards the PointGoal, walk, STOP within
0.2 m, as Habitat's goal follower) or `random` (uniform over the four
actions, STOP included).
"""

import argparse
import math
import random
import sys
import threading
import time

import cbor2
import zenoh

PROTOCOL_VERSION = 1
STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3
ACTION_ENCODING = "application/cbor;mast.Action/v1"


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router (default %(default)s)")
    p.add_argument("--namespace", default="mast", help="key-expression prefix (default %(default)s)")
    p.add_argument("--agent", choices=["goal", "random"], default="goal")
    p.add_argument("--episodes", type=int, default=0, help="exit after this many finished episodes (0: never)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random agent")
    p.add_argument("--turn-deg", type=float, default=10.0,
                   help="the sim's turn angle (sim.task.turn_deg; configs/tiny.toml: 30)")
    p.add_argument("--success-distance", type=float, default=0.2, help="STOP within this distance (m)")
    p.add_argument("--timeout", type=float, default=0, help="give up after this many seconds (0: never)")
    return p.parse_args()


class Agent:
    def __init__(self, args, session):
        self.args = args
        self.session = session
        self.rng = random.Random(args.seed)
        self.answered = {}  # env_id -> the last header answered, as a tuple
        self.lock = threading.Lock()
        self.counts = {"obs": 0, "actions": 0, "repeats": 0, "dropped": 0}
        self.episodes = []
        self.done = threading.Event()

    def choose(self, obs):
        if self.args.agent == "random":
            return self.rng.randrange(4)
        goal = obs["goal"]
        distance, angle = float(goal["distance"]), float(goal["angle"])
        if distance < self.args.success_distance:
            return STOP
        half_turn = math.radians(self.args.turn_deg) / 2
        if angle > half_turn:
            return LEFT  # positive angles are to the agent's left
        if angle < -half_turn:
            return RIGHT
        return FORWARD

    def on_obs(self, sample):
        try:
            obs = cbor2.loads(sample.payload.to_bytes())
            header = obs["header"]
            if header["version"] != PROTOCOL_VERSION:
                raise ValueError(f"protocol version {header['version']}")
        except Exception as e:  # malformed input never stops a service
            with self.lock:
                self.counts["dropped"] += 1
            print(f"dropped an observation on {sample.key_expr}: {e}", file=sys.stderr)
            return
        key = (header["run_id"], header["env_id"], header["episode_id"], header["step"])
        with self.lock:
            self.counts["obs"] += 1
            if obs["done"]:  # the episode's last observation: no action expected
                return
            # The sim re-sends an unanswered observation byte-identically
            # after its timeout: answer it again (our action may have been
            # lost), but count it.
            if self.answered.get(header["env_id"]) == key:
                self.counts["repeats"] += 1
            self.answered[header["env_id"]] = key
            self.counts["actions"] += 1
        action = {"header": header, "action": self.choose(obs), "behaviour": None}
        self.session.put(
            f"{self.args.namespace}/policy/{header['env_id']}/action",
            cbor2.dumps(action),
            encoding=zenoh.Encoding(ACTION_ENCODING),
        )

    def on_episode(self, sample):
        try:
            end = cbor2.loads(sample.payload.to_bytes())
            if end["header"]["version"] != PROTOCOL_VERSION:
                return
        except Exception:
            return
        m, h = end["metrics"], end["header"]
        with self.lock:
            self.episodes.append(m)
            n = len(self.episodes)
        print(f"episode env {h['env_id']} #{h['episode_id']}: success {int(m['success'])} "
              f"SPL {m['spl']:.3f} steps {m['steps']} geodesic {m['geodesic_distance']:.2f} m "
              f"path {m['path_length']:.2f} m", flush=True)
        if self.args.episodes and n >= self.args.episodes:
            self.done.set()


def main():
    args = parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{args.connect}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Wait for the router however long it takes to come up (a client gives
    # up at once by default), so the agent can start before `mast up`.
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    session = zenoh.open(conf)
    agent = Agent(args, session)
    ns = args.namespace
    subs = [
        session.declare_subscriber(f"{ns}/sim/*/obs", agent.on_obs),
        session.declare_subscriber(f"{ns}/sim/*/episode", agent.on_episode),
    ]
    print(f"{args.agent} agent connected to {args.connect}, namespace {ns}", flush=True)
    start = time.monotonic()
    try:
        while not agent.done.wait(0.5):
            if args.timeout and time.monotonic() - start > args.timeout:
                print("timed out", file=sys.stderr)
                break
    except KeyboardInterrupt:
        pass
    for s in subs:
        s.undeclare()
    eps = agent.episodes
    if eps:
        success = sum(bool(m["success"]) for m in eps) / len(eps)
        spl = sum(float(m["spl"]) for m in eps) / len(eps)
        print(f"{len(eps)} episodes: success {success:.3f}, SPL {spl:.3f}; "
              f"{agent.counts['actions']} actions, {agent.counts['repeats']} repeats answered, "
              f"{agent.counts['dropped']} observations dropped", flush=True)
    session.close()
    return 0 if eps and (not args.episodes or len(eps) >= args.episodes) else 1


if __name__ == "__main__":
    sys.exit(main())
