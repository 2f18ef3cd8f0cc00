"""The actor's spool: atomic files, resends until acked, and the end-to-end guarantee —
kill -9 the replay mid-stream, restart it, and every episode is stored exactly once."""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support.bus import PYTHON, endpoint, free_port, make_episode, start_router, stop, tat_process, wait_until
from tat.actor.spool import LEDGER, SUFFIX, TMP_PREFIX, Spool, SpoolBusy, SpooledSender, claim_pooled_spool, claim_spool
from tat.bus.access import pool_ids, write_access
from tat.bus.schemas import Ack, Episode, SchemaError, decode
from tat.replay.store import FILENAME

pytestmark = pytest.mark.timeout(60)

HERE = Path(__file__).parent


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_spool_writes_atomically_and_lists_oldest_first(tmp_path: Path) -> None:
    (tmp_path / f"{TMP_PREFIX}half-written-1").write_bytes(b"partial")  # a crash mid-write
    Spool(tmp_path)  # a reader: the file may be a live owner's write in flight
    assert [p.name for p in tmp_path.glob(TMP_PREFIX + "*")] == [f"{TMP_PREFIX}half-written-1"]
    spool = Spool(tmp_path, owned=True)  # the claimant: it is an earlier owner's, cut short
    assert not list(tmp_path.glob(TMP_PREFIX + "*"))
    for i in range(3):
        spool.write(f"a.b.{i}", b"payload %d" % i)
        time.sleep(0.01)  # distinct mtimes
    assert spool.ids() == ["a.b.0", "a.b.1", "a.b.2"] and len(spool) == 3
    assert spool.read("a.b.1") == b"payload 1"
    assert not list(tmp_path.glob(TMP_PREFIX + "*"))
    assert spool.remove("a.b.1") and not spool.remove("a.b.1")
    assert spool.read("a.b.1") is None
    assert Spool(tmp_path).ids() == ["a.b.0", "a.b.2"]  # what a restarted actor finds
    with pytest.raises(ValueError):
        spool.write("../escape", b"x")
    # The ledger keeps every id spooled, acknowledged or not, across restarts.
    assert Spool(tmp_path).finished() == ["a.b.0", "a.b.1", "a.b.2"]
    Spool(tmp_path).write("a.c.0", b"after a restart")
    assert spool.finished() == ["a.b.0", "a.b.1", "a.b.2", "a.c.0"] and "a.c.0" in spool.ids()


def test_sender_resends_until_acked(tmp_path: Path) -> None:
    sent: list[bytes] = []
    clock = FakeClock()
    sender = SpooledSender(Spool(tmp_path), "a", sent.append, retry_after=5.0, clock=clock)
    ids = [sender.new_id() for _ in range(3)]
    assert len(set(ids)) == 3 and all(i.startswith(f"a.{sender.boot}.") for i in ids)
    for i in ids:
        sender.send(make_episode("a", 0, episode_id=i))
    assert len(sent) == 3 and sender.pending == 3 and len(list(tmp_path.glob("*" + SUFFIX))) == 3
    assert decode(sent[0], Episode).id == ids[0]
    clock.now += 4.9
    assert sender.resend_due() == 0
    assert sender.on_ack(Ack("a", (ids[0], "unknown.id"), "r")) == 1
    assert sender.on_ack(Ack("other-actor", (ids[1],), "r")) == 0
    clock.now += 0.2
    assert sender.resend_due() == 2 and [decode(p, Episode).id for p in sent[3:]] == ids[1:]
    assert sender.resend_due() == 0  # not again before retry_after
    sender.on_ack(Ack("a", tuple(ids), "r"))
    assert sender.pending == 0 and not sender.spool.ids() and [p.name for p in tmp_path.iterdir()] == [LEDGER]
    # publish -> ack seconds: 4.9 for the first, 0 since their resend for the others
    assert sender.take_latencies() == pytest.approx([4.9, 0.0, 0.0]) and sender.take_latencies() == []


def test_a_restarted_sender_resends_the_spool_at_once_and_survives_publish_errors(tmp_path: Path) -> None:
    def broken(payload: bytes) -> None:
        raise RuntimeError("session closed")

    first = SpooledSender(Spool(tmp_path), "a", broken, retry_after=60.0)
    first.send(make_episode("a", 1, episode_id="a.x.1"))  # spooled even though publish failed
    sent: list[bytes] = []
    second = SpooledSender(Spool(tmp_path), "a", sent.append, retry_after=60.0)
    assert second.pending == 1 and second.resend_due() == 1
    assert decode(sent[0], Episode).id == "a.x.1"


def test_invalid_episodes_fail_at_the_sender(tmp_path: Path) -> None:
    sender = SpooledSender(Spool(tmp_path), "a", lambda p: None)
    ep = make_episode("a", 1)
    with pytest.raises(SchemaError):
        sender.send(Episode(**{**ep.__dict__, "total_return": 1e6}))
    with pytest.raises(ValueError):
        sender.send(make_episode("b", 1))
    assert sender.pending == 0 and not list(tmp_path.iterdir())  # not spooled, not in the books


# === kill -9 =========================================================================

def _count(store: Path) -> int:
    try:
        with sqlite3.connect(f"file:{store / FILENAME}?mode=ro", uri=True) as db:
            return db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    except sqlite3.OperationalError:  # not created yet
        return 0


def _replay(store: Path, port: int, log: Path) -> subprocess.Popen:
    return tat_process(["replay", "--store", str(store), "--connect", endpoint(port), "--run", "crash",
                        "--id", "r0", "--metrics-interval", "1"], log)


def _publisher(tmp_path: Path, port: int, count: int) -> subprocess.Popen:
    """Once the replay is ready: an actor's spooled sender publishing `count` episodes, resending after 0.5 s."""
    wait_until(lambda: "ready" in (tmp_path / "replay.log").read_text(), 15, "the replay")
    return subprocess.Popen(
        [PYTHON, str(HERE / "support" / "bus.py"), "publish", "--connect", endpoint(port), "--run", "crash",
         "--actor", "spooler", "--spool", str(tmp_path / "spool"), "--count", str(count),
         "--interval", "0.02", "--retry-after", "0.5", "--timeout", "40"],
        stdout=subprocess.PIPE, stderr=open(tmp_path / "publisher.log", "wb"))


def _stored_ids(store: Path) -> list[str]:
    with sqlite3.connect(store / FILENAME) as db:
        return [r[0] for r in db.execute("SELECT id FROM episodes ORDER BY seq")]


@pytest.mark.slow
def test_kill_9_of_the_replay_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    count = 150
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    store = tmp_path / "store"
    replay = _replay(store, port, tmp_path / "replay.log")
    publisher = None
    try:
        publisher = _publisher(tmp_path, port, count)
        wait_until(lambda: _count(store) >= 30, 20, "30 episodes stored")
        replay.send_signal(signal.SIGKILL)
        replay.wait(5)
        stored_at_kill = _count(store)
        assert stored_at_kill < count, "the kill must happen mid-stream"
        time.sleep(0.5)  # the publisher keeps sending into the void meanwhile
        replay = _replay(store, port, tmp_path / "replay2.log")
        out, _ = publisher.communicate(timeout=45)
        assert publisher.returncode == 0, (tmp_path / "publisher.log").read_text()
        report = json.loads(out)
        assert report["pending"] == 0 and report["resent"] > 0
        assert not list((tmp_path / "spool").glob("*" + SUFFIX))  # acks emptied the spool
    finally:
        if publisher and publisher.poll() is None:
            publisher.kill()
        assert stop(replay) == 0
        stop(router)
    ids = _stored_ids(store)
    assert len(ids) == count == len(set(ids))
    assert set(ids) == {f"spooler.{report['boot']}.{i}" for i in range(1, count + 1)}


@pytest.mark.slow
def test_a_frozen_replay_drops_the_copies_it_is_sent_meanwhile(tmp_path: Path) -> None:
    """SIGSTOP of the replay for 3 s, under the sessions' 10 s lease: what the actor sends
    waits, and it sends copies of what is unacknowledged (resend after 0.5 s). Once let go,
    the replay stores each episode once and counts the copies it dropped."""
    import zenoh

    from tat.bus.monitor import RunMonitor
    from tat.bus.session import Keys, make_config

    count = 120
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    store = tmp_path / "store"
    replay = _replay(store, port, tmp_path / "replay.log")
    session = zenoh.open(make_config([endpoint(port)], [], mode="client"))
    monitor = RunMonitor(session, Keys("crash"))
    publisher = None
    try:
        publisher = _publisher(tmp_path, port, count)
        wait_until(lambda: _count(store) >= 20, 20, "20 episodes stored")
        replay.send_signal(signal.SIGSTOP)
        time.sleep(3.0)
        assert _count(store) < count, "the freeze must happen mid-stream"
        replay.send_signal(signal.SIGCONT)
        out, _ = publisher.communicate(timeout=45)
        assert publisher.returncode == 0, (tmp_path / "publisher.log").read_text()
        assert json.loads(out)["pending"] == 0
        wait_until(lambda: monitor.value("replay", "replay/duplicates", 0.0) > 0, 10, "the copies counted")
    finally:
        if publisher and publisher.poll() is None:
            publisher.kill()
        replay.send_signal(signal.SIGCONT)
        monitor.close()
        session.close()
        assert stop(replay) == 0
        stop(router)
    ids = _stored_ids(store)
    assert len(ids) == count == len(set(ids))


def test_a_full_spool_pauses_the_sender_until_acks_make_room(tmp_path: Path) -> None:
    import threading

    from tat.bus.schemas import Ack

    published: list[bytes] = []
    sender = SpooledSender(Spool(tmp_path), "a", published.append, retry_after=0.05, max_pending=2, wait_s=0.02)
    first, second, third = (make_episode("a", i, episode_id=sender.new_id()) for i in range(3))
    sender.send(first)
    sender.send(second)
    done = threading.Event()
    worker = threading.Thread(target=lambda: (sender.send(third), done.set()), daemon=True)
    worker.start()
    try:
        time.sleep(0.3)
        assert not done.is_set() and sender.pending == 2 and len(list(tmp_path.glob("*" + SUFFIX))) == 2
        assert len(published) > 2  # resent while waiting, so that the acks can come
        sender.on_ack(Ack("a", (first.id,), "r"))
        worker.join(5)
    finally:
        sender.stop.set()  # never leave the waiting thread behind
    assert done.is_set() and sender.pending == 2 and sender.paused_s > 0
    assert {p.stem for p in tmp_path.glob("*" + SUFFIX)} == {second.id, third.id}


def test_a_full_disk_pauses_the_sender_and_drops_nothing(tmp_path: Path, monkeypatch) -> None:
    import errno

    spool = Spool(tmp_path)
    real_write, failures = spool.write, [3]

    def write(episode_id: str, payload: bytes) -> None:
        if failures[0]:
            failures[0] -= 1
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(episode_id, payload)
    monkeypatch.setattr(spool, "write", write)
    sender = SpooledSender(spool, "a", lambda payload: None, wait_s=0.01)
    episode = make_episode("a", 0, episode_id=sender.new_id())
    sender.send(episode)
    assert failures[0] == 0 and sender.pending == 1 and spool.ids() == [episode.id]
    monkeypatch.setattr(spool, "write", lambda *_: (_ for _ in ()).throw(OSError(errno.EACCES, "denied")))
    with pytest.raises(PermissionError):  # not a lack of room: raised, not waited on
        sender.send(make_episode("a", 1, episode_id=sender.new_id()))


def test_an_actor_claims_its_spool_and_a_free_one_lives_on(tmp_path: Path) -> None:
    """Ids are stable: an id in use is refused, and an actor without one takes over a spool
    whose process is gone (a recreated container), with what it left unacknowledged."""
    held = claim_spool(tmp_path, "actor-0", lambda: "unused")
    with pytest.raises(SpoolBusy, match="in use"):
        claim_spool(tmp_path, "actor-0", lambda: "unused")
    Spool(tmp_path / "host-1").write("host-1.b.1", b"left unacknowledged")
    proc = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom pathlib import Path\n"
                             "from tat.actor.spool import claim_spool\n"
                             "claim_spool(Path(sys.argv[1]), None, str)\nprint('held', flush=True)\n"
                             "time.sleep(60)", str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        fresh = claim_spool(tmp_path, None, lambda: "host-2")  # host-1 is held by the live process
        assert fresh.actor_id == "host-2"
    finally:
        proc.kill()
        proc.wait()
    os.close(fresh.fd)
    taken = claim_spool(tmp_path, None, lambda: "host-3")  # kill -9 let go of host-1
    assert taken.actor_id == "host-1" and Spool(taken.directory).ids() == ["host-1.b.1"]
    assert claim_spool(tmp_path, None, lambda: "host-4").actor_id == "host-2"
    os.close(held.fd)
    assert claim_spool(tmp_path, "actor-0", lambda: "unused").directory == tmp_path / "actor-0"


def test_an_actor_without_an_id_never_takes_a_named_actors_spool(tmp_path: Path) -> None:
    """`tat run`'s actor-0 is down (being restarted) with episodes unacknowledged: an id-less
    actor on the same spool root makes a new spool instead of taking actor-0's."""
    named = claim_spool(tmp_path, "actor-0", lambda: "unused")
    Spool(named.directory).write("actor-0.b.1", b"left unacknowledged")
    os.close(named.fd)  # the process ended: the lock is free
    idless = claim_spool(tmp_path, None, lambda: "host-1")
    assert idless.actor_id == "host-1" and Spool(idless.directory).ids() == []
    back = claim_spool(tmp_path, "actor-0", lambda: "unused")
    assert Spool(back.directory).ids() == ["actor-0.b.1"]


def test_replicas_take_one_password_each_from_the_pool(tmp_path: Path) -> None:
    """docker-compose.yml's replicas share one spool volume and one folder of actor passwords
    (`tat access init --actors N --role-dirs`): each takes the first id no live replica holds,
    a stopped one's id (with its spool) goes to the next, and a full pool says how to grow it."""
    access = write_access(tmp_path / "access", "r", actors=[f"actor-{i}" for i in range(11)])
    pool_dir = tmp_path / "pool"
    pool_dir.mkdir()
    for i in (10, 2, 0, 1):  # a 10 between 1 and 2 would be a plain sort's order
        (pool_dir / f"actor-{i}.secret").write_text(access.secret(f"actor-{i}").read_text())
    (pool_dir / "credentials").write_text("actor:stale\n")  # not an <id>.secret: ignored
    pool = pool_ids(pool_dir)
    assert pool == ["actor-0", "actor-1", "actor-2", "actor-10"]
    spools = tmp_path / "spool"
    claims = [claim_pooled_spool(spools, pool, None) for _ in pool]
    assert [c.actor_id for c in claims] == pool
    with pytest.raises(SpoolBusy, match="each of the pool's 4 actor passwords is in use.*--actors N --keep"):
        claim_pooled_spool(spools, pool, None)
    Spool(claims[1].directory).write("actor-1.b.1", b"left unacknowledged")
    os.close(claims[1].fd)  # actor-1's container stopped
    again = claim_pooled_spool(spools, pool, None)
    assert again.actor_id == "actor-1" and Spool(again.directory).ids() == ["actor-1.b.1"]
    assert claim_spool(spools, None, lambda: "host-1").actor_id == "host-1", "an id-less actor leaves pool spools"
    with pytest.raises(ValueError, match="no password for actor id 'actor-7'"):
        claim_pooled_spool(spools, pool, "actor-7")
    os.close(claims[3].fd)
    assert claim_pooled_spool(spools, pool, "actor-10").directory == spools / "actor-10"


def test_a_pool_file_must_hold_its_own_actor(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="holds no actor's"):
        pool_ids(tmp_path)
    (tmp_path / "actor-0.secret").write_text("actor-1:pw\n")  # copied under the wrong name
    with pytest.raises(ValueError, match="another user than 'actor-0'"):
        pool_ids(tmp_path)
    with pytest.raises(ValueError, match="not a folder"):
        pool_ids(tmp_path / "missing")


def test_tat_actor_refuses_a_bad_pool_at_once(tmp_path: Path) -> None:
    """Before TensorFlow loads: one line, exit 2."""
    for extra, said in (([], "holds no actor's"), (["--credentials", str(tmp_path / "x")], "not both")):
        done = subprocess.run([PYTHON, "-m", "tat.cli", "actor", "--credentials-pool", str(tmp_path),
                               "--spool", str(tmp_path / "spool"), *extra], capture_output=True, text=True, timeout=30)
        assert done.returncode == 2 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
