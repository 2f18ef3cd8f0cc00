"""Helpers for the bus, replay and spool tests: synthetic episodes, real processes, ports.

Also a script: `python tests/support/bus.py publish ...` is the spool-backed publisher process
of test_spool.py (the actor service does not exist yet; this is its outbox alone).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tat.bus.schemas import Episode
from tat.supervise import free_port, port_open  # noqa: F401 (the tests' helpers)
from tat.supervise import wait_for as wait_until  # noqa: F401

PYTHON = sys.executable
START_TIMEOUT = 15.0


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def make_episode(actor: str, seq: int, moves: int = 20, rng: np.random.Generator | None = None,
                 agent: str = "expi", terminal: bool = True, episode_id: str | None = None) -> Episode:
    """A valid random episode: valid actions, policies on valid actions, rewards of 1 s."""
    rng = rng or np.random.default_rng(seq)
    n = moves + 1
    valid = rng.random((n, 10)) < 0.5
    valid[:, 0] = True  # idle is always valid
    actions = np.array([rng.choice(np.flatnonzero(v)) for v in valid[:-1]], dtype=np.uint8)
    policies = rng.random((moves, 10)).astype(np.float32) * valid[:-1]
    policies /= policies.sum(axis=1, keepdims=True)
    rewards = np.ones(moves, np.float32)
    rewards[-1] = 0.5 if terminal else 1.0
    return Episode(
        id=episode_id or f"{actor}.t.{seq}", actor=actor, agent=agent, weights_version=seq // 10,
        maps=rng.integers(0, 0xD0, (n, 13, 13), dtype=np.uint8), gold=rng.uniform(0, 100, n).astype(np.float32),
        target=rng.integers(0, 13, (n, 2), dtype=np.uint8), valid=valid, actions=actions,
        policies=policies.astype(np.float32), rewards=rewards, total_return=float(rewards.sum()),
        terminal=terminal, created=time.time(), wall_time=0.25, timing={"search_s": 0.2})


def tat_process(args: list[str], log: Path) -> subprocess.Popen:
    """`python -m tat.cli <args>` with stdout and stderr going to `log`."""
    out = open(log, "ab")
    return subprocess.Popen([PYTHON, "-m", "tat.cli", *args], stdout=out, stderr=subprocess.STDOUT)


def start_router(port: int, log: Path) -> subprocess.Popen:
    proc = tat_process(["router", "--listen", endpoint(port)], log)
    wait_until(lambda: port_open(port) or proc.poll() is not None, START_TIMEOUT, "the router to listen")
    assert proc.poll() is None, log.read_text()
    return proc


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGTERM and wait; the exit code (kill -9 if it does not stop in time)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
    return proc.returncode


# === The spool-backed publisher process ==============================================

def publish_main(argv: list[str]) -> int:
    """Send `count` episodes through a BusSender, then resend until all are acknowledged."""
    import zenoh

    from tat.actor.spool import BusSender, Spool
    from tat.bus.session import Keys, make_config

    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--actor", required=True)
    p.add_argument("--spool", type=Path, required=True)
    p.add_argument("--count", type=int, required=True)
    p.add_argument("--interval", type=float, default=0.01)
    p.add_argument("--retry-after", type=float, default=0.5)
    p.add_argument("--timeout", type=float, default=40.0)
    a = p.parse_args(argv)
    deadline = time.monotonic() + a.timeout
    with zenoh.open(make_config([a.connect], [], "client")) as session:
        sender = BusSender(session, Keys(a.run), a.actor, Spool(a.spool), retry_after=a.retry_after)
        for seq in range(a.count):
            sender.send(make_episode(a.actor, seq, moves=10, episode_id=sender.new_id()))
            sender.resend_due()
            time.sleep(a.interval)
        while sender.pending and time.monotonic() < deadline:
            sender.resend_due()
            time.sleep(0.05)
        print(json.dumps({"pending": sender.pending, "acked": sender.acked, "resent": sender.resent,
                          "boot": sender.boot}), flush=True)
        sender.close()
    return 0 if sender.pending == 0 else 1


if __name__ == "__main__":
    if sys.argv[1:2] == ["publish"]:
        os.environ.setdefault("PYTHONUNBUFFERED", "1")
        sys.exit(publish_main(sys.argv[2:]))
    sys.exit(f"usage: {sys.argv[0]} publish ...")
