"""Helpers of the learner and evaluator tests: real episodes, the services as processes."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import zenoh

from support.bus import endpoint, tat_process, wait_until
from tat.bus.schemas import Ack, Episode, Weights, decode, encode
from tat.bus.session import BusError, Keys, payload_of, query, reliable_publisher
from tat.sim.client import TatClient

WAIT = 40.0
"""Seconds a test waits for a process to start (TensorFlow's import) or to answer."""


def play_uniform(address: tuple[str, int], actor: str, seq: int, moves: int, rng: np.random.Generator,
                 agent: str = "expi") -> Episode:
    """An episode of up to `moves` uniformly random valid actions on a real tat-server."""
    with TatClient(*address) as client:
        obs = [client.reset()]
        actions, rewards = [], []
        while len(actions) < moves and not (obs[-1].terminal or obs[-1].truncated):
            a = int(rng.choice(np.flatnonzero(obs[-1].valid)))
            actions.append(a)
            obs.append(client.step(a))
            rewards.append(obs[-1].reward)
    valid = np.stack([o.valid for o in obs]).astype(bool)
    policies = valid[:-1] / valid[:-1].sum(axis=1, keepdims=True)
    if agent == "dqn":
        policies = np.zeros_like(policies)
    r = np.asarray(rewards, np.float32)
    return Episode(id=f"{actor}.u.{seq}", actor=actor, agent=agent, weights_version=0,
                   maps=np.stack([o.map for o in obs]), gold=np.array([o.gold for o in obs], np.float32),
                   target=np.array([o.target for o in obs], np.uint8), valid=valid,
                   actions=np.array(actions, np.uint8), policies=policies.astype(np.float32), rewards=r,
                   total_return=float(r.astype(np.float64).sum()), terminal=bool(obs[-1].terminal),
                   created=time.time(), wall_time=0.1)


def publish_episodes(session: zenoh.Session, keys: Keys, episodes: list[Episode], timeout: float = 30) -> None:
    """Publish episodes as an actor does and wait until the replay has acknowledged them all."""
    acked: set[str] = set()
    actor = episodes[0].actor
    sub = session.declare_subscriber(keys.ack(actor), lambda s: acked.update(decode(payload_of(s), Ack).episode_ids))
    time.sleep(0.2)
    pub = reliable_publisher(session, keys.trajectory(actor))
    try:
        for ep in episodes:
            pub.put(encode(ep))
        wait_until(lambda: acked >= {e.id for e in episodes}, timeout, f"acks of {len(episodes)} episodes")
    finally:
        pub.undeclare()
        sub.undeclare()


def latest_weights(session: zenoh.Session, keys: Keys) -> Weights | None:
    try:
        return decode(query(session, keys.weights_latest, b"", timeout=2.0), Weights)
    except BusError:
        return None


def wait_version(session: zenoh.Session, keys: Keys, version: int, proc: subprocess.Popen, log: Path,
                 timeout: float = WAIT) -> Weights:
    """The learner's latest weights once their version is >= `version` (fails if it dies)."""
    def ready() -> Weights | None:
        assert proc.poll() is None, log.read_text()
        w = latest_weights(session, keys)
        return w if w is not None and w.version >= version else None
    return wait_until(ready, timeout, f"weights version {version}", poll_s=0.2)


def start_replay(store: Path, router_port: int, run: str, log: Path) -> subprocess.Popen:
    return tat_process(["replay", "--store", str(store), "--connect", endpoint(router_port), "--run", run,
                        "--metrics-interval", "0.5"], log)


def start_learner(router_port: int, run: str, log: Path, *extra: str) -> subprocess.Popen:
    return tat_process(["learner", "--network", "tiny", "--connect", endpoint(router_port), "--run", run,
                        "--seed", "1", "--dashboard", "off", *extra], log)
