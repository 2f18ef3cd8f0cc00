"""The bus: key expressions, the zenoh session config, and publishing/query helpers.

Every key lives under `tat/<run>/` so several runs can share one router::

    tat/<run>/trajectory/<actor>          Episode        actor -> replay   BLOCK, reliable
    tat/<run>/ack/<actor>                 Ack            replay -> actor   DROP (retries cover loss)
    tat/<run>/weights                     Weights        learner -> all    BLOCK, reliable
    tat/<run>/weights/latest              queryable      learner: the newest Weights
    tat/<run>/eval/<version>              EvalResult     evaluator -> all  BLOCK
    tat/<run>/metrics/<component>/<id>    Metrics        anyone            DROP (telemetry)
    tat/<run>/replay/sample               queryable      SampleRequest -> Positions
    tat/<run>/replay/transitions          queryable      TransitionsRequest -> Transitions
    tat/<run>/replay/episodes             queryable      EpisodesRequest -> EpisodeBatch
    tat/<run>/replay/returns              queryable      ReturnsRequest -> Returns

Messages are in `tat.bus.schemas` (and `tat.replay.messages`). Measured with zenoh 1.10.2:

* Congestion control DROP (the default) lost most messages of a fast publisher (131 of 2000
  50 kB puts arrived through a router); BLOCK delivered all 2000 — so episodes and weights
  block. Acks and metrics use DROP: they are small, a lost ack only costs one resend (the
  replay deduplicates), and a lossy path cannot take part in a back-pressure deadlock.
* A peer that does not listen cannot be reached through a router (the router does not
  broker between peers, even with peers_failover_brokering); so services that go through a
  router run in client mode (the CLI default). A client cannot open without a router up, but
  reconnects (and re-declares) by itself when the router restarts.
* Shared memory is on by default; it is turned off here because segments left in /dev/shm
  by a SIGTERMed process outlive it.
"""
from __future__ import annotations

import argparse
import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tat.bus.wire import NAME

if TYPE_CHECKING:  # zenoh is imported where it is used, so `tat --help` does not load it
    import zenoh

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
PROTOCOLS = ("tcp/", "tls/")
"""Links the bus uses: plain TCP, or TLS (the router's certificate checked against a CA)."""
DEFAULT_RUN = "default"
QUERY_TIMEOUT = 10.0


class BusError(RuntimeError):
    """A query got no usable reply (timeout, error reply, or no queryable)."""


def check_name(name: str, what: str = "name") -> str:
    """`name` if it is one safe key-expression chunk, else ValueError."""
    if not NAME.fullmatch(name):
        raise ValueError(f"{what} {name!r} must match {NAME.pattern}")
    return name


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run."""

    run: str = DEFAULT_RUN

    def __post_init__(self) -> None:
        check_name(self.run, "run name")

    @property
    def root(self) -> str:
        return f"tat/{self.run}"

    def trajectory(self, actor: str) -> str:
        return f"{self.root}/trajectory/{check_name(actor, 'actor id')}"

    @property
    def trajectories(self) -> str:
        """Every actor's trajectory key (what the replay subscribes to)."""
        return f"{self.root}/trajectory/*"

    def ack(self, actor: str) -> str:
        return f"{self.root}/ack/{check_name(actor, 'actor id')}"

    @property
    def acks(self) -> str:
        """Every actor's ack key (what the replay publishes on)."""
        return f"{self.root}/ack/*"

    @property
    def weights(self) -> str:
        return f"{self.root}/weights"

    @property
    def weights_latest(self) -> str:
        return f"{self.root}/weights/latest"

    def eval(self, version: int) -> str:
        return f"{self.root}/eval/{int(version)}"

    @property
    def evals(self) -> str:
        return f"{self.root}/eval/*"

    def metrics(self, component: str, id: str) -> str:
        return f"{self.root}/metrics/{check_name(component, 'component')}/{check_name(id, 'id')}"

    def component_metrics(self, component: str) -> str:
        """Every instance's metrics key of one component."""
        return f"{self.root}/metrics/{check_name(component, 'component')}/*"

    @property
    def all_metrics(self) -> str:
        return f"{self.root}/metrics/**"

    @property
    def replay_sample(self) -> str:
        return f"{self.root}/replay/sample"

    @property
    def replay_transitions(self) -> str:
        return f"{self.root}/replay/transitions"

    @property
    def replay_episodes(self) -> str:
        return f"{self.root}/replay/episodes"

    @property
    def replay_returns(self) -> str:
        return f"{self.root}/replay/returns"

    @property
    def replay_positions(self) -> str:
        """Stored positions of seeded episodes, for an actor to search again (reanalyse)."""
        return f"{self.root}/replay/positions"

    def reanalysed(self, actor: str) -> str:
        return f"{self.root}/reanalysed/{check_name(actor, 'actor id')}"

    @property
    def reanalysed_all(self) -> str:
        """Every actor's reanalysed key (what the replay subscribes to)."""
        return f"{self.root}/reanalysed/*"

    @staticmethod
    def last_chunk(key: str) -> str:
        """The final chunk of a concrete key, e.g. the actor id of a trajectory key."""
        return str(key).rsplit("/", 1)[-1]


# === Session ========================================================================

def make_config(connect: list[str], listen: list[str], mode: str = "peer") -> zenoh.Config:
    """A zenoh Config with exactly these tcp endpoints, multicast scouting and shm off."""
    import zenoh

    if mode not in MODES:
        raise ValueError(f"mode {mode!r} not in {MODES}")
    for endpoint in (*connect, *listen):
        if not endpoint.startswith(PROTOCOLS):
            raise ValueError(f"endpoint {endpoint!r}: only tcp/<host>:<port> and tls/<host>:<port> endpoints are used")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # An empty list means "listen nowhere" rather than zenoh's default tcp/[::]:0 for peers.
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def read_secret(path: Path) -> tuple[str, str]:
    """(user, password) from a `user:password` file (`tat access init` writes them), or
    ValueError saying what is wrong without quoting the password."""
    try:
        text = Path(path).read_text().strip()
    except OSError as exc:
        raise ValueError(f"cannot read the credentials file {path}: {exc.strerror}") from None
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise ValueError(f"{path} is not one `user:password` line (write it with `tat access init`)")
    return user, password


def authenticate(config: zenoh.Config, credentials: Path) -> None:
    """Make a client config log in with the user and password of the file `credentials`."""
    user, password = read_secret(credentials)
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))


def trust(config: zenoh.Config, ca: Path) -> None:
    """Make a client config accept a tls/ router whose certificate `ca` signed."""
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(Path(ca).resolve())))


def add_session_args(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """--connect, --listen, --mode and --run, as zenoh's examples/common.py does."""
    g = parser.add_argument_group("bus")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help=f"zenoh endpoint to connect to, repeatable (default {DEFAULT_ROUTER} in client mode)")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                   help="zenoh endpoint to listen on, repeatable (e.g. tcp/127.0.0.1:7450)")
    g.add_argument("--mode", "-m", choices=MODES[:2], default=default_mode,
                   help=f"zenoh session mode (default {default_mode}: everything through the router)")
    g.add_argument("--run", default=DEFAULT_RUN, type=run_name,
                   help=f"run name: all keys live under tat/<run>/ (default {DEFAULT_RUN})")
    g.add_argument("--credentials", type=Path, default=None, metavar="FILE",
                   help="log in to a router that has access control with this `user:password` file "
                        "(written by `tat access init`)")
    g.add_argument("--tls-ca", type=Path, default=None, metavar="FILE",
                   help="the CA certificate that signed the router's, for tls/ endpoints "
                        "(`tat access init --tls-host`)")
    g.add_argument("--alive-file", type=Path, default=None, metavar="PATH",
                   help="touch this file every few seconds while the service works (container health checks)")


def endpoint(text: str) -> str:
    """argparse type of --connect/--listen: tcp/<host>:<port> or tls/<host>:<port>."""
    host, sep, port = text[4:].rpartition(":")
    if not text.startswith(PROTOCOLS) or not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"{text!r} is not tcp/<host>:<port> or tls/<host>:<port> "
                                         "(e.g. tcp/127.0.0.1:7447)")
    return text


def name_type(what: str) -> Callable[[str], str]:
    """An argparse `type` accepting one safe key-expression chunk (`check_name`)."""
    def parse(text: str) -> str:
        return check_name(text, what)
    parse.__name__ = what.replace(" ", "_")  # argparse names the type in its error message
    return parse


run_name = name_type("run name")
"""argparse type of --run."""


def open_session(config: zenoh.Config, command: str) -> zenoh.Session:
    """zenoh.open, or SystemExit with one line saying what failed and what to do (a router
    that does not answer, an endpoint that cannot be listened on) instead of zenoh's trace."""
    import zenoh

    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        reason = re.sub(r"\s*at /\S+\.rs:\d+\.?", "", str(exc)).strip()  # zenoh's source locations
        if "connect" in reason.lower():
            hint = ("is the router running? start one with `tat router`, or point --connect at one; "
                    "a router with access control also needs --credentials")
        else:
            hint = "is the port taken by another process? choose another with --listen"
        raise SystemExit(f"tat {command}: {reason} ({hint})") from None


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The session config of a command that called `add_session_args`."""
    connect = list(args.connect)
    if not connect and (args.mode == "client" or not args.listen):  # a client needs a router
        connect = [DEFAULT_ROUTER]
    config = make_config(connect, list(args.listen), args.mode)
    if args.tls_ca is not None:
        if not args.tls_ca.is_file():
            raise SystemExit(f"tat: the CA certificate {args.tls_ca} does not exist (`tat access init --tls-host` "
                             "writes ca.pem)")
        trust(config, args.tls_ca)
    if args.credentials is not None:
        try:
            authenticate(config, args.credentials)
        except ValueError as exc:
            raise SystemExit(f"tat: {exc}") from None
    return config


# === Publishing and querying ========================================================

def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher that blocks rather than drops when queues are full (episodes, weights)."""
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def put_reliable(session: zenoh.Session, key: str, payload: bytes) -> None:
    """One blocking put (for rare messages that must arrive, e.g. an EvalResult)."""
    import zenoh

    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def put_lossy(session: zenoh.Session, key: str, payload: bytes) -> None:
    """One put that never blocks the caller (acks, metrics)."""
    import zenoh

    session.put(key, payload, congestion_control=zenoh.CongestionControl.DROP)


def payload_of(sample: zenoh.Sample | zenoh.Query) -> bytes:
    """The payload bytes of a sample or query (b"" for a query without one)."""
    p = sample.payload
    return b"" if p is None else p.to_bytes()


def query(session: zenoh.Session, key: str, payload: bytes, timeout: float = QUERY_TIMEOUT) -> bytes:
    """The payload of the first successful reply to a get on `key`, or BusError.

    An error reply raises BusError with the queryable's text, which starts with a reason.
    """
    errors: list[str] = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        elif reply.err is not None:
            errors.append(reply.err.payload.to_bytes().decode("utf-8", "replace"))
    if errors:
        raise BusError(errors[0])
    raise BusError(f"no reply on {key} within {timeout} s")


def serve_latest(session: zenoh.Session, key: str, latest: Callable[[], bytes | None]) -> zenoh.Queryable:
    """A queryable on `key` replying with `latest()` (e.g. the newest encoded Weights).

    `latest` runs on a zenoh thread and must be quick; None replies "empty: ...".
    """
    def on_query(q: zenoh.Query) -> None:
        with q:
            value = latest()
            if value is None:
                q.reply_err(f"empty: nothing published on {key} yet".encode())
            else:
                q.reply(key, value)
    return session.declare_queryable(key, on_query)
