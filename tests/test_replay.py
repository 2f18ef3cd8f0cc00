"""The replay: its store and window alone, then the real service — as a `tat replay`
process behind a `tat router` process, and in-process for the cases that need a fresh one."""
from __future__ import annotations

import contextlib
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from support.bus import endpoint, free_port, make_episode, start_router, stop, tat_process, wait_until
from tat.bus.schemas import Ack, Episode, Metrics, Reanalysed, SchemaError, decode, encode
from tat.bus.session import BusError, Keys, make_config, payload_of, put_reliable, query, reliable_publisher
from tat.replay.client import ReplayClient, ReplayError
from tat.replay.config import ReplayConfig
from tat.replay.messages import Returns
from tat.replay.service import ReplayService
from tat.replay.stats import Stats
from tat.replay.store import FILENAME, Store
from tat.replay.window import MoveWindow
from tat.supervise import WaitTimeout

pytestmark = pytest.mark.timeout(60)

MAX_PAYLOAD = 1 << 20


# === Store ==========================================================================

def test_store_deduplicates_and_survives_reopening(tmp_path: Path) -> None:
    eps = [make_episode("a", i, moves=5 + i) for i in range(4)]
    store = Store(tmp_path)
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store.db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    assert store.add([(e, encode(e)) for e in eps[:3]]) == [1, 2, 3]
    assert store.add([(eps[1], encode(eps[1])), (eps[3], encode(eps[3])), (eps[3], encode(eps[3]))]) == [None, 4, None]
    store.close()
    store = Store(tmp_path)
    assert (store.episodes, store.moves, store.newest) == (4, 5 + 6 + 7 + 8, 4)
    assert store.ids() == [e.id for e in eps]
    assert [s for s, _ in store.after(1, 10, 1 << 30)] == [2, 3, 4]
    assert [s for s, _ in store.after(0, 2, 1 << 30)] == [1, 2]
    assert [s for s, _ in store.after(0, 10, 1)] == [1]  # over budget: still one, never stuck
    assert decode(store.recent(8)[0], Episode) == eps[3]
    assert [decode(p, Episode).id for p in store.recent(9)] == [eps[2].id, eps[3].id]
    store.close()


# === Window =========================================================================

def _numbered(actor: str, seq: int, moves: int, first: int, terminal: bool = True) -> Episode:
    """An episode whose state t has gold = first + t, so samples show where they came from."""
    ep = make_episode(actor, seq, moves=moves, terminal=terminal)
    return Episode(**{**ep.__dict__, "gold": np.arange(first, first + moves + 1, dtype=np.float32)})


def test_ingest_rates_are_over_the_last_minute_not_between_bursts() -> None:
    """K games end together, so episodes come in bursts: between two bursts a rate over the
    few seconds since the last snapshot reads 0; over a minute it reads what arrives."""
    now = [0.0]
    stats = Stats(clock=lambda: now[0], window_s=60.0)

    def rate_at(t: float, stored: int = 0) -> float:
        now[0] = t
        stats.count("stored", stored)
        stats.count("stored_positions", 30 * stored)
        return stats.snapshot({})["replay/stored_per_s"]

    assert rate_at(5, 16) == pytest.approx(16 / 5)
    assert rate_at(10) == pytest.approx(16 / 10)  # no new burst: not 0
    assert rate_at(40, 16) == pytest.approx(32 / 40)
    assert rate_at(64) == pytest.approx(32 / 64)  # still within a minute of the start
    assert rate_at(90) == pytest.approx(16 / 80)  # the first burst (before 10 s) has left the window
    assert rate_at(160) == 0.0  # a minute and more without episodes
    assert stats.snapshot({})["replay/stored_positions_per_s"] == 0.0


def test_positions_come_from_the_last_n_moves_only() -> None:
    window = MoveWindow(capacity=50)
    first = 0
    for seq in range(10):
        window.add(_numbered("a", seq, 20, first * 1000))
        first += 1
    assert window.total == 200 and 50 <= window.held < 70
    rng = np.random.default_rng(1)
    pos = window.sample_positions(2000, last=50, rng=rng)
    # the last 50 moves: 10 of episode 7, all of episodes 8 and 9
    assert set(np.unique(pos.gold // 1000)) == {7, 8, 9}
    assert pos.gold[pos.gold // 1000 == 7].min() >= 7000 + 10
    assert pos.window == 50
    ep9 = [g for g in pos.gold if g >= 9000]
    assert len(set(ep9)) == 20  # every move of the newest episode, not its final state
    small = window.sample_positions(500, last=5, rng=rng)
    assert set(small.gold) <= {9015.0, 9016.0, 9017.0, 9018.0, 9019.0}


def _seeded(actor: str, seq: int, moves: int, seed: int | None) -> Episode:
    ep = make_episode(actor, seq, moves=moves)
    return Episode(**{**ep.__dict__, "seed": seed})


def test_stored_positions_rebuild_from_their_episodes_and_reanalysed_targets_replace_the_stored() -> None:
    window = MoveWindow(capacity=100)
    eps = [_seeded("a", 1, 12, 2**64 - 1), _seeded("a", 2, 12, None), _seeded("a", 3, 12, 7)]
    for ep in eps:
        window.add(ep)
    rng = np.random.default_rng(2)
    got = window.stored_positions(200, last=100, rng=rng)
    by_id = {ep.id: ep for ep in eps}
    assert set(got.episode_ids) == {"a.t.1", "a.t.3"}  # the unseeded episode hands out nothing
    for i, (ep_id, t) in enumerate(zip(got.episode_ids, got.moves.tolist())):
        ep = by_id[ep_id]
        assert got.seeds[i] == ep.seed
        assert np.array_equal(got.actions_of(i), ep.actions[:t])
        assert np.array_equal(got.maps[i], ep.maps[t]) and got.gold[i] == ep.gold[t]
        assert tuple(got.target[i]) == tuple(ep.target[t])
    assert len(set(got.moves[np.array(got.episode_ids) == "a.t.3"].tolist())) > 5
    # new targets for move 4 of episode 3 and for an episode no longer held
    idle = np.zeros((1, 10), np.float32)
    idle[0, 0] = 1.0  # idle is valid in every state of make_episode
    applied, gone = window.reanalysed(Reanalysed("x", 9, ("a.t.3", "a.t.99"), np.array([4, 0], np.int32),
                                                 np.concatenate([idle, idle]), np.array([55.0, 1.0], np.float32)))
    assert (applied, gone) == (1, 1)
    pos = window.sample_positions(3000, last=100, rng=rng)
    row = np.flatnonzero([(m == eps[2].maps[4]).all() for m in pos.maps])
    assert len(row) > 0 and np.all(pos.policies[row] == idle) and np.all(pos.root_values[row] == 55.0)
    assert np.array_equal(eps[2].policies[4], make_episode("a", 3, moves=12).policies[4])  # the episode as stored
    other = np.flatnonzero([(m == eps[2].maps[5]).all() for m in pos.maps])
    assert len(other) > 0 and np.all(pos.policies[other] == eps[2].policies[5])
    # a move the episode does not have, or probability where an action is invalid: nothing applied
    invalid = np.flatnonzero(~eps[2].valid[6])[0]
    bad = np.zeros((2, 10), np.float32)
    bad[:, invalid] = 1.0
    for moves, policies in ((np.array([4, 12], np.int32), np.concatenate([idle, idle])),
                            (np.array([4, 6], np.int32), np.concatenate([idle * 0.5 + bad[:1] * 0.5, bad[:1]]))):
        with pytest.raises(ValueError):
            window.reanalysed(Reanalysed("x", 10, ("a.t.3", "a.t.3"), moves, policies, np.zeros(2, np.float32)))
    after = window.sample_positions(3000, last=100, rng=rng)
    kept = np.flatnonzero([(m == eps[2].maps[4]).all() for m in after.maps])
    assert len(kept) > 0 and np.all(after.root_values[kept] == 55.0)  # not 0.0: the refused rows left no trace
    # targets searched with older weights than those in place are not applied
    uniform = (eps[2].valid[4] / eps[2].valid[4].sum()).astype(np.float32)[None]
    older = Reanalysed("x", 8, ("a.t.3",), np.array([4], np.int32), uniform, np.array([1.0], np.float32))
    assert window.reanalysed(older) == (0, 1)
    # a reply stays under its byte budget: each row carries the moves before it
    few = window.stored_positions(200, last=100, rng=rng, max_bytes=3 * 256 + 40)
    assert 1 <= len(few) <= 3 and int(few.moves.sum()) + 256 * len(few) <= 3 * 256 + 40
    empty = MoveWindow(capacity=10)
    empty.add(_seeded("b", 1, 5, None))
    with pytest.raises(LookupError, match="seeded"):
        empty.stored_positions(4, last=10, rng=rng)


def test_transitions_pair_each_move_with_the_next_state() -> None:
    window = MoveWindow(capacity=5000)
    window.add(_numbered("a", 0, 6, 0, terminal=True))
    window.add(_numbered("a", 1, 4, 100, terminal=False))
    tr = window.sample_transitions(500, last=5000, rng=np.random.default_rng(2))
    np.testing.assert_array_equal(tr.next_gold, tr.gold + 1)
    assert set(tr.gold[tr.done]) == {5.0}  # only the last move of the destroyed episode
    assert 103.0 in set(tr.gold[~tr.done])  # the cut episode's last move bootstraps
    ep = window._entries[0].episode
    rows = tr.gold < 100
    np.testing.assert_array_equal(tr.actions[rows], ep.actions[tr.gold[rows].astype(int)])
    np.testing.assert_array_equal(tr.next_valid[rows], ep.valid[tr.gold[rows].astype(int) + 1])


# === In-process service =============================================================

@contextmanager
def replay_in_process(store: Path, run: str = "inproc") -> Iterator[ReplayClient]:
    """A ReplayService thread on a listening peer session, and a client session's ReplayClient."""
    port = free_port()
    with zenoh.open(make_config([], [endpoint(port)], "peer")) as service_session, \
            zenoh.open(make_config([endpoint(port)], [], "client")) as client_session:
        stop_event = threading.Event()
        service = ReplayService(ReplayConfig(store=store, run=run, metrics_interval=1.0), service_session)
        thread = threading.Thread(target=service.run, args=(stop_event,), daemon=True)
        thread.start()
        client = ReplayClient(client_session, Keys(run), timeout=2.0)
        try:
            wait_until(lambda: _answers(client), 10, "the replay to answer")
            yield client
        finally:
            stop_event.set()
            thread.join(10)
            assert not thread.is_alive()


def _answers(client: ReplayClient) -> bool:
    try:
        client.episodes(0, 1)
        return True
    except ReplayError:
        return False


def _publish_and_wait_acks(session: zenoh.Session, keys: Keys, eps: list[Episode], timeout: float = 30) -> set[str]:
    acked: set[str] = set()
    actor = eps[0].actor
    sub = session.declare_subscriber(keys.ack(actor), lambda s: acked.update(decode(payload_of(s), Ack).episode_ids))
    time.sleep(0.2)
    pub = reliable_publisher(session, keys.trajectory(actor))
    for payload in [encode(e) for e in eps]:
        pub.put(payload)
    try:
        wait_until(lambda: acked >= {e.id for e in eps}, timeout, f"acks of {len(eps)} episodes")
    finally:
        pub.undeclare()
        sub.undeclare()
    return acked


def test_an_empty_replay_answers_none_and_a_restarted_one_reloads(tmp_path: Path) -> None:
    with replay_in_process(tmp_path) as client:
        assert client.sample(8) is None
        assert client.transitions(8) is None
        assert client.episodes(0).items == ()
        _publish_and_wait_acks(client.session, client.keys, [make_episode("r", i, moves=4) for i in range(3)])
    with replay_in_process(tmp_path) as client:
        batch = client.sample(100)
        assert batch is not None and batch.window == 12
        assert client.episodes(0).newest == 3


def test_self_play_returns_per_version_are_exact_after_duplicates_and_a_restart(tmp_path: Path) -> None:
    # seq // 10 is the weights version: versions 0, 1 and 2 with 10, 10 and 5 episodes
    eps = [make_episode("sp", i, moves=4 + i % 7) for i in range(25)]
    with replay_in_process(tmp_path) as client:
        assert len(client.returns()) == 0
        _publish_and_wait_acks(client.session, client.keys, eps)
        _publish_and_wait_acks(client.session, client.keys, eps[:5])  # resent: acked, not counted again
        live = client.returns()
    with replay_in_process(tmp_path) as client:
        reloaded = client.returns()
        newer = client.returns(since=1)
    for rows in (live, reloaded):
        assert rows.versions.tolist() == [0, 1, 2] and rows.episodes.tolist() == [10, 10, 5]
        for i, version in enumerate(rows.versions):
            returns = np.array([e.total_return for e in eps if e.weights_version == version])
            assert rows.mean[i] == pytest.approx(returns.mean()) and rows.std[i] == pytest.approx(returns.std())
    assert newer.versions.tolist() == [1, 2]


def test_a_returns_reply_out_of_range_is_refused() -> None:
    good = Returns(np.array([0, 3]), np.array([2, 1]), np.array([30.0, 41.5]), np.array([1.0, 0.0]))
    assert decode(encode(good), Returns).versions.tolist() == [0, 3]
    for bad in (Returns(np.array([3, 0]), np.array([2, 1]), np.array([30.0, 41.5]), np.array([1.0, 0.0])),
                Returns(np.array([0, 3]), np.array([0, 1]), np.array([30.0, 41.5]), np.array([1.0, 0.0])),
                Returns(np.array([0, 3]), np.array([2, 1]), np.array([30.0, np.nan]), np.array([1.0, 0.0]))):
        with pytest.raises(SchemaError, match="range"):
            decode(encode(bad), Returns)


# === The replay as processes behind a router ========================================

@dataclass
class Cluster:
    router: subprocess.Popen
    port: int
    replay: subprocess.Popen
    session: zenoh.Session
    keys: Keys
    client: ReplayClient
    store: Path
    log: Path


def start_replay(store: Path, router_port: int, run: str, log: Path) -> subprocess.Popen:
    return tat_process(["replay", "--store", str(store), "--connect", endpoint(router_port), "--run", run,
                        "--id", "r0", "--max-payload", str(MAX_PAYLOAD), "--metrics-interval", "0.3",
                        "--window", "10010", "--transitions", "50"], log)  # 10 episodes of the cut


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    tmp = tmp_path_factory.mktemp("cluster")
    port = free_port()
    router = start_router(port, tmp / "router.log")
    replay = start_replay(tmp / "store", port, "proc", tmp / "replay.log")
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as session:
            keys = Keys("proc")
            client = ReplayClient(session, keys, timeout=2.0)
            wait_until(lambda: replay.poll() is not None or _answers(client), 15, "the replay process")
            assert replay.poll() is None, (tmp / "replay.log").read_text()
            yield Cluster(router, port, replay, session, keys, client, tmp / "store", tmp / "replay.log")
    finally:
        assert stop(replay) == 0, (tmp / "replay.log").read_text()
        stop(router)


def _stored(store: Path, actor: str) -> tuple[int, int]:
    """(rows, distinct ids) of `actor` in the store, read by a second SQLite connection."""
    with sqlite3.connect(f"file:{store / FILENAME}?mode=ro", uri=True) as db:
        return db.execute("SELECT COUNT(*), COUNT(DISTINCT id) FROM episodes WHERE actor = ?", (actor,)).fetchone()


def test_200_fast_episodes_are_stored_exactly_once(cluster: Cluster) -> None:
    eps = [make_episode("fast", i, moves=20) for i in range(200)]
    _publish_and_wait_acks(cluster.session, cluster.keys, eps)
    assert _stored(cluster.store, "fast") == (200, 200)
    # Resending (what a spool does after a lost ack) is acknowledged again but not stored again.
    _publish_and_wait_acks(cluster.session, cluster.keys, eps[:20])
    assert _stored(cluster.store, "fast") == (200, 200)
    ids, cursor = [], 0
    while True:
        page = cluster.client.episodes(after=cursor, limit=64)
        if not page.items:
            break
        ids += [ep.id for _, ep in page.items if ep.actor == "fast"]
        cursor = page.items[-1][0]
    assert ids == [e.id for e in eps]  # in the order they came


def test_learner_queries(cluster: Cluster) -> None:
    newest = cluster.client.episodes(0, 1).newest
    eps = [make_episode("learn", i, moves=10, terminal=i != 2) for i in range(5)]
    _publish_and_wait_acks(cluster.session, cluster.keys, eps)
    page = cluster.client.episodes(after=newest, limit=50)
    assert [ep for _, ep in page.items] == eps and page.newest == newest + 5
    assert [s for s, _ in page.items] == list(range(newest + 1, newest + 6))
    pos = cluster.client.sample(64)
    assert pos is not None and pos.maps.shape == (64, 13, 13) and pos.features().shape == (64, 13, 13, 8)
    assert 50 <= pos.window <= 10010 and np.all(pos.values >= 0)
    assert np.all(pos.valid[np.arange(64), pos.actions])
    tr = cluster.client.transitions(32)
    assert tr is not None and tr.next_maps.shape == (32, 13, 13) and tr.done.dtype == bool
    # The transition buffer is the last 50 moves: the 5 episodes of 10 moves just sent.
    learn_maps = {ep.maps[t].tobytes() for ep in eps for t in range(10)}
    assert all(m.tobytes() in learn_maps for m in tr.maps)


def _metrics(session: zenoh.Session, keys: Keys) -> tuple[list[Metrics], zenoh.Subscriber]:
    got: list[Metrics] = []
    sub = session.declare_subscriber(keys.metrics("replay", "r0"), lambda s: got.append(decode(payload_of(s), Metrics)))
    return got, sub


def test_malformed_and_oversized_messages_are_counted_and_serving_goes_on(cluster: Cluster) -> None:
    import pickle

    import msgpack

    metrics, sub = _metrics(cluster.session, cluster.keys)
    pub = reliable_publisher(cluster.session, cluster.keys.trajectory("bad"))
    wrong_version = msgpack.unpackb(encode(make_episode("bad", 1)))
    wrong_version["schema"] = 99
    for payload in [b"\xc1garbage", pickle.dumps({"x": 1}), msgpack.packb(wrong_version),
                    b"\0" * (2 * MAX_PAYLOAD), encode(make_episode("someone-else", 2)),
                    encode(make_episode("bad", 3, moves=MAX_PAYLOAD // 200))]:
        pub.put(payload)
    want = {"replay/rejected/not_msgpack": 2, "replay/rejected/version": 1, "replay/rejected/oversized": 2,
            "replay/rejected/actor_mismatch": 1}
    wait_until(lambda: metrics and all(metrics[-1].values.get(k, 0) >= v for k, v in want.items()), 10,
               f"metrics counting {want}")
    assert cluster.replay.poll() is None
    assert "rejected message" in cluster.log.read_text()
    _publish_and_wait_acks(cluster.session, cluster.keys, [make_episode("bad", 4)])
    assert cluster.client.sample(4) is not None
    with pytest.raises(BusError, match="^bad_request"):
        query(cluster.session, cluster.keys.replay_sample, b"not a request", timeout=2)
    values = metrics[-1].values
    assert values["replay/episodes"] >= 1 and values["replay/positions"] >= values["replay/episodes"]
    assert "replay/stored_per_s" in values and values["replay/rejected"] >= 6
    pub.undeclare()
    sub.undeclare()


def test_every_attack_of_a_rogue_actor_is_refused_with_its_reason_and_the_replay_goes_on(cluster: Cluster) -> None:
    """Issue 27's attacks (`tat.rogue`): each is refused in one step and counted under its
    reason, nothing of them is stored, a stored episode keeps its contents when another one
    comes under its id, and the replay stores and serves on."""
    from collections import Counter

    from tat.rogue import attacks, squat

    metrics, sub = _metrics(cluster.session, cluster.keys)
    honest = make_episode("honest", 1)
    _publish_and_wait_acks(cluster.session, cluster.keys, [honest])
    wait_until(lambda: bool(metrics), 10, "the replay's metrics")
    before = dict(metrics[-1].values)
    sent = attacks(cluster.keys, rogue="rogue", victim="honest") + [squat(cluster.keys, honest)]
    publishers = {a.key: reliable_publisher(cluster.session, a.key) for a in sent}
    for attack in sent:
        publishers[attack.key].put(attack.payload)
    want = Counter(a.reason for a in sent if a.reason)
    assert len(want) >= 9

    def counted() -> bool:
        now = metrics[-1].values
        return all(now.get(f"replay/rejected/{r}", 0) - before.get(f"replay/rejected/{r}", 0) >= n
                   for r, n in want.items())
    wait_until(counted, 15, f"the replay counting {dict(want)}")
    assert cluster.replay.poll() is None
    assert _stored(cluster.store, "rogue") == (0, 0)
    with sqlite3.connect(f"file:{cluster.store / FILENAME}?mode=ro", uri=True) as db:
        (payload,), = db.execute("SELECT payload FROM episodes WHERE id = ?", (honest.id,)).fetchall()
    assert decode(payload, Episode) == honest
    _publish_and_wait_acks(cluster.session, cluster.keys, [make_episode("honest", 2)])
    assert _stored(cluster.store, "honest") == (2, 2)
    assert cluster.client.sample(4) is not None
    for publisher in publishers.values():
        publisher.undeclare()
    sub.undeclare()


def test_the_cut_allows_the_sliver_of_a_step_the_server_may_add() -> None:
    """The server steps to min(t + dt, max_time): at dt = 0.1 the sums fall short of 10 s
    and a truncated episode has 101 moves, the last a sliver (seen on the real server)."""
    assert ReplayConfig(store=Path("s"), dt=0.1, max_time=10.0).max_moves == 101
    assert ReplayConfig(store=Path("s")).max_moves == 1001


def test_a_window_that_ten_episodes_of_the_cut_would_fill_is_refused_at_start() -> None:
    """One episode at the cut may be at most a tenth of the window: else a single long episode,
    honest or hostile, pushes most of the training data out (the too_long check alone allows
    max_time / dt moves whatever the window)."""
    with pytest.raises(ValueError, match=r"window 5000 must hold 10 episodes .* 1001 moves each.*>= 10010"):
        ReplayConfig(store=Path("s"), window=5000)
    assert ReplayConfig(store=Path("s"), window=10010).window == 10010
    assert ReplayConfig(store=Path("s"), window=1000, max_time=99.0).max_moves == 100


def test_reanalysed_targets_of_weights_newer_than_the_learners_are_refused(cluster: Cluster) -> None:
    """No target may claim weights the learner has not published (one of 2**53 would win over
    every real target for good): refused as version_ahead until such a version is out."""
    from tat.bus.schemas import Weights

    metrics, sub = _metrics(cluster.session, cluster.keys)
    wait_until(lambda: bool(metrics), 10, "the replay's metrics")
    before = metrics[-1].values.get("replay/rejected/version_ahead", 0)
    targets = encode(Reanalysed("ahead", 7, ("ahead.t.0",), np.zeros(1, np.int32), np.full((1, 10), 0.1, np.float32),
                                np.zeros(1, np.float32)))
    put_reliable(cluster.session, cluster.keys.reanalysed("ahead"), targets)
    wait_until(lambda: metrics[-1].values.get("replay/rejected/version_ahead", 0) > before, 10, "version_ahead")
    put_reliable(cluster.session, cluster.keys.weights,
                 encode(Weights(9, "v:0", (np.zeros(2, np.float32),), learner="l", boot=1)))
    time.sleep(1.0)
    seen = metrics[-1].values.get("replay/rejected/version_ahead", 0)
    put_reliable(cluster.session, cluster.keys.reanalysed("ahead"), targets)
    wait_until(lambda: metrics[-1].values.get("replay/reanalysed_stale", 0) >= 1, 10, "a target taken (stale here)")
    assert metrics[-1].values.get("replay/rejected/version_ahead", 0) == seen
    sub.undeclare()


def test_sigterm_stops_the_replay_cleanly(tmp_path: Path, cluster: Cluster) -> None:
    proc = start_replay(tmp_path / "store", cluster.port, "other", tmp_path / "replay.log")
    client = ReplayClient(cluster.session, Keys("other"), timeout=2.0)
    wait_until(lambda: _answers(client), 15, "the second replay")
    t0 = time.monotonic()
    assert stop(proc) == 0
    assert time.monotonic() - t0 < 3
    assert "replay r0 stopped" in (tmp_path / "replay.log").read_text()


# === A full disk ======================================================================

@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A real 4 MB filesystem (tmpfs), so that the disk really fills; skipped where this
    process may not mount one."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.slow
def test_a_full_disk_stops_the_acks_with_one_line_and_storing_resumes_when_space_returns(
        small_disk: Path, tmp_path: Path) -> None:
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    log = tmp_path / "replay.log"
    replay = start_replay(small_disk / "store", port, "full", log)
    keys = Keys("full")
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as session:
            client = ReplayClient(session, keys, timeout=2.0)
            wait_until(lambda: replay.poll() is not None or _answers(client), 15, "the replay process")
            _publish_and_wait_acks(session, keys, [make_episode("d", i) for i in range(3)])
            filler = small_disk / "filler"
            with open(filler, "wb") as f:  # fill what is left of the disk
                with contextlib.suppress(OSError):
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
            refused = [make_episode("d", i) for i in range(3, 40)]
            with pytest.raises(WaitTimeout):
                _publish_and_wait_acks(session, keys, refused, timeout=8)
            wait_until(lambda: "cannot store episodes" in log.read_text(), 10, "the replay's line about the disk")
            filler.unlink()  # space returns; the actors' spools resend what was not acknowledged
            acked = _publish_and_wait_acks(session, keys, refused, timeout=30)
            assert acked >= {e.id for e in refused}
            wait_until(lambda: "storing again after" in log.read_text(), 10, "the replay's line about recovering")
    finally:
        assert stop(replay) == 0, log.read_text()
        stop(router)
    text = log.read_text()
    assert text.count("cannot store episodes") == 1 and "Traceback" not in text, text
    assert _stored(small_disk / "store", "d") == (40, 40)
