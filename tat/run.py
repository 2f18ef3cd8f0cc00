"""`tat run`: the whole system on one machine, as separate processes.

A zenoh router, the replay service, the learner, the evaluator and N actors, each a
`tat <command>` child process talking over the bus on loopback (`tat.supervise`), started
here for `tat run`, `tat smoke` (`tat.smoke`), `tat chaos` and each leg of `tat compare`.
`tat run` trains until Ctrl-C, printing progress; stopping checkpoints the learner, draws
the learning curve and prints a summary (`tat.run_summary`), and the next `tat run` with the
same --dir resumes from its store and checkpoint. Its settings are `tat.run_config`'s, kept in
its run.json (`tat.run_settings`); its command line is `tat.run_cli`."""
from __future__ import annotations

import logging
import sys
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from tat.actor.config import ActorConfig
from tat.bus.access import AccessFiles, write_access
from tat.bus.lifecycle import stop_on_signals
from tat.bus.monitor import RunMonitor
from tat.bus.options import argv
from tat.bus.session import Keys, authenticate, make_config
from tat.bus.signing import Verifier, make_pair
from tat.evaluator.config import EvalConfig
from tat.learner.config import LearnerConfig
from tat.replay.config import ReplayConfig
from tat.run_config import RunConfig, forwarded, service_config
from tat.run_settings import start_index
from tat.run_summary import finish, run_records
from tat.supervise import GiveUp, Keeper, Supervisor, port_open, wait_for

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)


KEEPER_POLL_S = 1.0
"""Seconds between looks for children that exited (restarted with back-off, tat.supervise)."""


# === a run's processes ================================================================

def start_system(sup: Supervisor, c: RunConfig) -> None:
    """Router first (everyone connects to it), then the services, then the actors."""
    start_router(sup, c)
    start_services(sup, c)


def start_router(sup: Supervisor, c: RunConfig, shared: AccessFiles | None = None) -> None:
    """The run's router on 127.0.0.1:<port>, listening when this returns; with `shared`, the
    access files of several runs on this router (`tat compare`), already written."""
    if port_open(c.port):
        raise RuntimeError(f"127.0.0.1:{c.port} is taken: is another run going? (choose --port)")
    protect = []
    if shared is not None:
        protect = ["--access", str(shared.directory)]
    elif c.secure:  # a password per actor; a resumed run keeps the passwords it has
        write_access(c.access.directory, c.run, actors=c.actor_ids, keep_passwords=True)
        protect = ["--access", str(c.access.directory)]
    sup.start("router", "router", "--listen", c.endpoint, *protect)
    wait_for(lambda: port_open(c.port), 30, "the router to listen", poll_s=0.2)


def start_services(sup: Supervisor, c: RunConfig) -> None:
    """Replay, learner and evaluator, then the actors, on the router at `c.endpoint` (several
    runs with different names may share one router: their keys are tat/<run>/…). The learner
    signs its weights with the run's private key, every other service checks them with the
    public one (`tat.bus.signing`), the pair made here at the first start. Each process gets
    its own seed for this start of the run (`process_seeds`, `start_index`)."""
    bus = ["--connect", c.endpoint, "--run", c.run]
    keys = make_pair(c.signing.directory)  # a resumed run keeps its pair
    seeds = process_seeds(c, start_index(c.root))
    replay = service_config(c, ReplayConfig, store=c.root / "replay", weights_key=keys.public, seed=seeds["replay"])
    sup.start("replay", "replay", *argv(replay, (*forwarded(ReplayConfig), "store", "weights_key", "seed")), *bus,
              *c.credentials("replay"))
    learner = service_config(c, LearnerConfig, checkpoint_dir=c.root / "learner", log_dir=c.root / "tensorboard",
                             dashboard=c.dashboard, seed=seeds["learner"], signing_key=keys.private)
    sup.start("learner", "learner", *argv(learner, (*forwarded(LearnerConfig), "checkpoint_dir", "log_dir",
                                                    "dashboard", "seed", "signing_key")),
              *bus, *c.credentials("learner"))
    evaluator = service_config(c, EvalConfig, store=c.root / "eval", weights_key=keys.public, seed=seeds["eval"])
    sup.start("eval", "eval", *argv(evaluator, (*forwarded(EvalConfig), "store", "weights_key", "seed")), *bus,
              *c.credentials("evaluator"))
    for actor_id in c.actor_ids:
        actor = service_config(c, ActorConfig, actor_id=actor_id, spool_dir=c.root / "spool",
                               seed=seeds[actor_id], weights_key=keys.public)
        sup.start(actor_id, "actor", *argv(actor, (*forwarded(ActorConfig), "spool_dir", "seed", "weights_key")),
                  "--id", actor.actor_id, *bus, *c.credentials(actor.actor_id))


SEED_STREAMS = ("learner", "replay", "eval")
"""The services' streams of a run's seed, in order; actor i's is stream len(SEED_STREAMS) + i,
the same whatever --actors a resume chooses."""


def process_seeds(c: RunConfig, start: int = 0) -> dict[str, int | None]:
    """Each process's seed at the run's `start`-th start (0: the first): its own stream of the
    run's seed (numpy's SeedSequence with spawn key (start, stream)), so that no two processes
    share one (`seed + 1 + i` gave two runs whose seeds differ by one the same actor seeds,
    and `tat compare` numbers its seeds 1, 2, …) and a resume does not replay the first
    start's games. 32 bits, as keras's set_random_seed takes; all None without a seed."""
    names = (*SEED_STREAMS, *c.actor_ids)
    if c.seed is None:
        return dict.fromkeys(names)
    return {name: int(np.random.SeedSequence(c.seed, spawn_key=(start, stream)).generate_state(1)[0])
            for stream, name in enumerate(names)}


def open_monitor(c: RunConfig) -> tuple[zenoh.Session, RunMonitor]:
    import zenoh

    config = make_config([c.endpoint], [], mode="client")
    if c.secure:
        authenticate(config, c.access.secret("observer"))
    session = zenoh.open(config)
    return session, RunMonitor(session, Keys(c.run), verifier=run_verifier(c))


def run_verifier(c: RunConfig) -> Verifier | None:
    """The run's public key, to count only the weights its learner signed (None before the
    first start has made it)."""
    return Verifier.load(c.signing.public) if c.signing.public.is_file() else None


def report_dead(sup: Supervisor) -> str | None:
    dead = sup.dead()
    if not dead:
        return None
    child = dead[0]
    return f"{child.name} exited with {child.proc.returncode}; last lines of {child.log_path}:\n{child.tail()}"


def dashboard_url(address: str, path: str = "") -> str:
    """The URL of the learner's dashboard at host:port (a wildcard host is asked on loopback)."""
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    host = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"http://{f'[{host}]' if ':' in host else host}:{port}/{path}"


# === tat run ==========================================================================

def run_system(c: RunConfig, status_every_s: float = 10.0) -> int:
    """The whole system until Ctrl-C (0) or a process that keeps failing (1); then, every
    process stopped, the learning curve and the summary (`tat.run_summary.finish`)."""
    stop = stop_on_signals()
    c.root.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    # read while no evaluator writes: the bus will not say them again, and the best is the run's
    earlier = {r.version: r.mean_return for r in run_records(c.root, c.run)}
    with Supervisor(c.root / "logs") as sup:
        start_system(sup, c)
        session, monitor = open_monitor(c)
        print(f"run {c.run!r}: {c.actors} actors x {c.games} games, {c.agent}, M = {c.nodes}"
              + (f" ({c.root_selection} root)" if c.agent != "dqn" else "") + f", {c.schedule} schedule"
              + (f" (replay ratio {c.replay_ratio:g})" if c.schedule == "continuous" else "") + ", "
              f"{c.network} network, " + ("unseeded" if c.seed is None else f"seed {c.seed}")  # a run.json of before
              + f"; logs in {c.root / 'logs'}; Ctrl-C stops and checkpoints",
              flush=True)
        if c.dashboard:
            print(f"dashboard: {dashboard_url(c.dashboard)} (once the learner is up)", flush=True)
        try:
            code = watch(Keeper(sup), monitor, stop, began, status_every_s, earlier)
        finally:
            monitor.close()
            session.close()
            print("stopping every process (the learner checkpoints) …", flush=True)
    print(finish(c.run, c.root, time.monotonic() - began), flush=True)
    return code


def watch(keeper: Keeper, monitor: RunMonitor, stop: threading.Event, began: float, status_every_s: float,
          earlier: dict[int, float]) -> int:
    """Restart what exits and print the status line every `status_every_s` until `stop` (0) or
    the keeper gives up (1); `earlier`: the evaluations stored before this start (a resume's)."""
    next_status = time.monotonic() + status_every_s
    while not stop.wait(KEEPER_POLL_S):
        try:
            for event in keeper.check():
                print(time.strftime("%H:%M:%S ") + event, file=sys.stderr, flush=True)
        except GiveUp as exc:
            print(f"stopping: {exc}", file=sys.stderr)
            return 1
        if time.monotonic() >= next_status:
            next_status += status_every_s
            restarts = keeper.restarts
            extra = (" | restarts " + ", ".join(f"{k} x{v}" for k, v in restarts.items())) if restarts else ""
            print(time.strftime("%H:%M:%S ") + monitor.status_line(time.monotonic() - began, earlier) + extra,
                  flush=True)
    return 0
