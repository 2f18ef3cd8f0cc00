"""Access control on the bus: a real `tat router --access` on loopback and real zenoh clients
logging in with the credentials `tat access init` wrote.

The router must refuse a client without a password or with a wrong one, let each role do its
part, and drop what a role may not do: weights from anyone but the learner, episodes from
anyone but an actor, replay queries from an actor. (`tat smoke`, which runs with --secure,
shows that every service's grant is enough for the whole loop.)"""
from __future__ import annotations

import json
import stat
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from support.bus import PYTHON, endpoint, free_port, stop, tat_process, wait_until
from tat.bus.access import ROLES, AccessFiles, access_control, write_access, write_tls
from tat.bus.session import Keys, authenticate, make_config, put_reliable, reliable_publisher, trust

pytestmark = pytest.mark.slow  # `make test-fast` leaves it out

RUN = "acl"
KEYS = Keys(RUN)
SETTLE_S = 1.0
"""Time for a declaration to reach the router and the other clients."""


@pytest.fixture(scope="module")
def access(tmp_path_factory: pytest.TempPathFactory) -> AccessFiles:
    return write_access(tmp_path_factory.mktemp("access"), RUN)


@pytest.fixture(scope="module")
def router(access: AccessFiles, tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    port = free_port()
    log = tmp_path_factory.mktemp("router") / "router.log"
    proc = tat_process(["router", "--listen", endpoint(port), "--access", str(access.directory)], log)
    try:
        wait_until(lambda: proc.poll() is not None or "listening" in log.read_text(), 20, "the router")
        assert proc.poll() is None, log.read_text()
        assert "with the access control of" in log.read_text()
        yield port
    finally:
        stop(proc)
    text = log.read_text()
    for role in ROLES:  # passwords never reach a log
        password = access.secret(role).read_text().strip().partition(":")[2]
        assert password not in text


def login(where: int | str, credentials: Path | None, ca: Path | None = None) -> zenoh.Session:
    """A client session on a router port (plain TCP) or endpoint, with these credentials and CA."""
    config = make_config([endpoint(where) if isinstance(where, int) else where], [], mode="client")
    if ca is not None:
        trust(config, ca)
    if credentials is not None:
        authenticate(config, credentials)
    return zenoh.open(config)


class Inbox:
    """What a subscriber received, by key."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p in self.got]


def test_files_are_private_and_cover_every_role(access: AccessFiles) -> None:
    for path in (access.acl, access.users, *(access.secret(r) for r in ROLES)):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    assert stat.S_IMODE(access.directory.stat().st_mode) == 0o700
    users = dict(line.split(":", 1) for line in access.users.read_text().split())
    assert set(users) == set(ROLES)
    for role in ROLES:
        user, password = access.secret(role).read_text().strip().split(":", 1)
        assert (user, users[user]) == (role, password) and len(password) >= 24
    acl = json.loads(access.acl.read_text())
    assert acl == access_control(RUN) and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == set(ROLES)
    every_key = {k for rule in acl["rules"] for k in rule["key_exprs"]}
    assert all(k.startswith(f"tat/{RUN}/") for k in every_key)  # one run's keys only


def test_a_client_without_the_right_password_cannot_open(router: int, access: AccessFiles, tmp_path: Path) -> None:
    with pytest.raises(zenoh.ZError):
        login(router, None)
    wrong = tmp_path / "wrong.secret"
    wrong.write_text("learner:not-the-password\n")
    with pytest.raises(zenoh.ZError):
        login(router, wrong)
    with login(router, access.secret("observer")):  # and the right password opens
        pass


def test_only_the_learner_publishes_weights(router: int, access: AccessFiles) -> None:
    with login(router, access.secret("evaluator")) as evaluator, \
            login(router, access.secret("learner")) as learner, \
            login(router, access.secret("actor")) as actor, \
            login(router, access.secret("observer")) as observer:
        inbox = Inbox(evaluator, KEYS.weights)
        time.sleep(SETTLE_S)
        for name, session in (("actor", actor), ("observer", observer)):
            put_reliable(session, KEYS.weights, f"forged by {name}".encode())
            reliable_publisher(session, KEYS.weights).put(f"forged by a publisher of {name}".encode())
        reliable_publisher(learner, KEYS.weights).put(b"v1 from the learner")
        wait_until(lambda: inbox.payloads(), 10, "the learner's weights")
        time.sleep(SETTLE_S)
        assert inbox.payloads() == [b"v1 from the learner"]


def test_only_actors_publish_episodes_and_only_the_replay_acknowledges(router: int, access: AccessFiles) -> None:
    with login(router, access.secret("replay")) as replay, \
            login(router, access.secret("actor")) as actor, \
            login(router, access.secret("learner")) as learner, \
            login(router, access.secret("evaluator")) as evaluator:
        episodes = Inbox(replay, KEYS.trajectories)
        acks = Inbox(actor, KEYS.ack("actor-0"))
        time.sleep(SETTLE_S)
        for session in (learner, evaluator):
            reliable_publisher(session, KEYS.trajectory("actor-0")).put(b"forged episode")
            put_reliable(session, KEYS.ack("actor-0"), b"forged ack")
        reliable_publisher(actor, KEYS.trajectory("actor-0")).put(b"episode 1")
        put_reliable(replay, KEYS.ack("actor-0"), b"ack 1")
        wait_until(lambda: episodes.payloads() and acks.payloads(), 10, "the episode and its ack")
        time.sleep(SETTLE_S)
        assert episodes.payloads() == [b"episode 1"]
        assert acks.payloads() == [b"ack 1"]


def test_an_actor_with_its_own_password_publishes_and_hears_only_its_own_keys(tmp_path: Path) -> None:
    """`tat run --secure` gives each actor a password of its own (`actor_grant`): actor-0 can
    neither publish an episode under actor-1's key (squatting its ids) nor read actor-1's
    acks (learning them), and a resume with more actors keeps every password it had."""
    access = write_access(tmp_path / "access", RUN, actors=["actor-0", "actor-1"])
    users = dict(line.split(":", 1) for line in access.users.read_text().split())
    assert set(users) == {"learner", "replay", "evaluator", "observer", "actor-0", "actor-1"}
    port = free_port()
    proc = tat_process(["router", "--listen", endpoint(port), "--access", str(access.directory)], tmp_path / "r.log")
    try:
        wait_until(lambda: proc.poll() is not None or "listening" in (tmp_path / "r.log").read_text(), 20, "the router")
        with login(port, access.secret("replay")) as replay:
            episodes = Inbox(replay, KEYS.trajectories)  # subscribed before the actors connect, as in tat run
            time.sleep(SETTLE_S)
            a0, a1 = login(port, access.secret("actor-0")), login(port, access.secret("actor-1"))
            own_acks, others_acks = Inbox(a0, KEYS.ack("actor-0")), Inbox(a0, KEYS.ack("actor-1"))
            acks_of_1 = Inbox(a1, KEYS.ack("actor-1"))
            time.sleep(SETTLE_S)
            squat, own = (reliable_publisher(a0, KEYS.trajectory("actor-1")),
                          reliable_publisher(a0, KEYS.trajectory("actor-0")))
            time.sleep(SETTLE_S)  # declared a while before they put, as an actor's publisher is
            squat.put(b"squat on actor-1")
            own.put(b"episode of actor-0")
            put_reliable(replay, KEYS.ack("actor-1"), b"ack of actor-1")
            put_reliable(replay, KEYS.ack("actor-0"), b"ack of actor-0")
            wait_until(lambda: episodes.payloads() and own_acks.payloads() and acks_of_1.payloads(), 10, "the traffic")
            time.sleep(SETTLE_S)
            assert episodes.payloads() == [b"episode of actor-0"]
            assert own_acks.payloads() == [b"ack of actor-0"] and others_acks.payloads() == []
            a0.close()
            a1.close()
    finally:
        stop(proc)
    again = write_access(tmp_path / "access", RUN, actors=["actor-0", "actor-1", "actor-2"], keep_passwords=True)
    kept = dict(line.split(":", 1) for line in again.users.read_text().split())
    assert {u: kept[u] for u in users} == users and "actor-2" in kept


def serve(session: zenoh.Session, key: str, payload: bytes) -> None:
    """A queryable on `key` answering `payload`."""
    def on_query(q: zenoh.Query) -> None:
        with q:
            q.reply(q.key_expr, payload)

    session.declare_queryable(key, on_query)


def ask(session: zenoh.Session, key: str) -> list[bytes]:
    """The payloads of the successful replies to a get on `key`."""
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=3.0) if r.ok]


@pytest.mark.parametrize("key", [KEYS.replay_sample, KEYS.replay_returns])
def test_replay_queries_answer_the_learner_and_not_an_actor(router: int, access: AccessFiles, key: str) -> None:
    with login(router, access.secret("replay")) as replay, \
            login(router, access.secret("learner")) as learner, \
            login(router, access.secret("observer")) as observer, \
            login(router, access.secret("actor")) as actor:
        serve(replay, key, b"positions")
        time.sleep(SETTLE_S)
        assert ask(learner, key) == [b"positions"]
        assert ask(actor, key) == []
        # the self-play returns are for a dashboard to read; samples only for the learner
        assert ask(observer, key) == ([b"positions"] if key == KEYS.replay_returns else [])
        with login(router, access.secret("actor")) as forger:  # nor can an actor serve the replay's keys
            forger.declare_queryable(key, lambda q: q.reply(q.key_expr, b"forged"))
            time.sleep(SETTLE_S)
            assert ask(learner, key) == [b"positions"]


def test_reanalyse_actors_ask_for_positions_and_only_they_send_targets(router: int, access: AccessFiles) -> None:
    with login(router, access.secret("replay")) as replay, \
            login(router, access.secret("actor")) as actor, \
            login(router, access.secret("learner")) as learner, \
            login(router, access.secret("evaluator")) as evaluator:
        serve(replay, KEYS.replay_positions, b"stored positions")
        targets = Inbox(replay, KEYS.reanalysed_all)
        time.sleep(SETTLE_S)
        assert ask(actor, KEYS.replay_positions) == [b"stored positions"]
        assert ask(learner, KEYS.replay_positions) == []
        for session in (learner, evaluator):
            put_reliable(session, KEYS.reanalysed("actor-0"), b"forged targets")
        put_reliable(actor, KEYS.reanalysed("actor-0"), b"targets 1")
        wait_until(lambda: targets.payloads(), 10, "the actor's targets")
        time.sleep(SETTLE_S)
        assert targets.payloads() == [b"targets 1"]


def test_user_errors_are_one_line(tmp_path: Path) -> None:
    """A missing credentials file or access directory: one line, non-zero, no traceback."""
    for args, expected in ((["actor", "--credentials", str(tmp_path / "none.secret"), "--connect",
                             endpoint(free_port())], "cannot read the credentials file"),
                           (["router", "--listen", endpoint(free_port()), "--access", str(tmp_path)],
                            "tat access init")):
        done = subprocess.run([PYTHON, "-m", "tat.cli", *args], capture_output=True, text=True, timeout=60)
        assert done.returncode != 0
        assert expected in done.stderr and "Traceback" not in done.stderr, done.stderr
    again = subprocess.run([PYTHON, "-m", "tat.cli", "access", "init", str(tmp_path / "a")], capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 0 and "tat router --access" in again.stdout
    refused = subprocess.run([PYTHON, "-m", "tat.cli", "access", "init", str(tmp_path / "a")], capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode != 0 and "--force" in refused.stderr


def test_over_tls_only_clients_that_trust_the_ca_get_in(tmp_path: Path) -> None:
    """Runs across machines: the router serves tls/ with the certificate `tat access init
    --tls-host` made; a client that trusts the CA (and has its password) works, one without
    the CA, or speaking plain TCP to the TLS port, cannot connect."""
    files = write_access(tmp_path / "access", RUN)
    write_tls(files, ["127.0.0.1"])
    port = free_port()
    tls = f"tls/127.0.0.1:{port}"
    log = tmp_path / "router.log"
    proc = tat_process(["router", "--listen", tls, "--access", str(files.directory)], log)
    try:
        wait_until(lambda: proc.poll() is not None or "listening" in log.read_text(), 20, "the TLS router")
        assert proc.poll() is None, log.read_text()

        with login(tls, files.secret("evaluator"), files.ca) as evaluator, \
                login(tls, files.secret("learner"), files.ca) as learner:
            inbox = Inbox(evaluator, KEYS.weights)
            time.sleep(SETTLE_S)
            reliable_publisher(learner, KEYS.weights).put(b"v1 over TLS")
            wait_until(lambda: inbox.payloads() == [b"v1 over TLS"], 10, "weights over TLS")
        with pytest.raises(zenoh.ZError):
            login(tls, files.secret("learner"))  # the router's certificate is not trusted
        with pytest.raises(zenoh.ZError):
            login(port, files.secret("learner"), files.ca)  # plain TCP to a TLS port
    finally:
        stop(proc)


def test_one_acl_for_several_runs_grants_each_role_its_keys_in_each_run_and_nothing_else() -> None:
    """`tat compare`'s legs share one router: the same grants, in every leg's run only."""
    one, both = access_control(RUN), access_control([RUN, "other"])
    assert [r["id"] for r in both["rules"]] == [r["id"] for r in one["rules"]]
    assert both["subjects"] == one["subjects"] and both["policies"] == one["policies"]
    for single, double in zip(one["rules"], both["rules"]):
        assert double["key_exprs"] == single["key_exprs"] + [k.replace(f"tat/{RUN}/", "tat/other/", 1)
                                                             for k in single["key_exprs"]]
    with pytest.raises(ValueError, match="at least one run"):
        access_control([])
