"""The bus: keys, session config, message schemas (round trips and every rejection), and
real zenoh sessions on 127.0.0.1 — peer to client, and through a `tat router` process."""
from __future__ import annotations

import json
import pickle
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from support.bus import endpoint, free_port, make_episode, start_router, stop, tat_process, wait_until
from tat.bus.lifecycle import process_values
from tat.bus.schemas import (
    Ack,
    Episode,
    EvalResult,
    Metrics,
    Reanalysed,
    SchemaError,
    StoredPositions,
    StoredPositionsRequest,
    Weights,
    decode,
    encode,
)
from tat.bus.session import BusError, Keys, make_config, payload_of, put_lossy, query, reliable_publisher, serve_latest
from tat.cli import build_parser
from tat.net.weights import WeightsFeed
from tat.replay.messages import EpisodeBatch, EpisodesRequest, Positions, SampleRequest, Transitions
from tat.sim.observation import encode_states, to_tensor
from tat.sim.protocol import decode_observation, encode_observation
from tat.supervise import port_open

pytestmark = pytest.mark.timeout(60)


# === Keys and config ================================================================

def test_keys_live_under_the_run() -> None:
    k = Keys("exp1")
    assert k.trajectory("a-1") == "tat/exp1/trajectory/a-1"
    assert k.trajectories == "tat/exp1/trajectory/*"
    assert k.ack("a-1") == "tat/exp1/ack/a-1"
    assert (k.weights, k.weights_latest) == ("tat/exp1/weights", "tat/exp1/weights/latest")
    assert k.eval(7) == "tat/exp1/eval/7"
    assert k.metrics("replay", "r0") == "tat/exp1/metrics/replay/r0"
    assert (k.replay_sample, k.replay_episodes) == ("tat/exp1/replay/sample", "tat/exp1/replay/episodes")
    assert Keys.last_chunk("tat/exp1/trajectory/a-1") == "a-1"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a*", "$x", "a b", ".hidden", "x" * 65])
def test_names_that_are_not_one_safe_chunk_are_refused(bad: str) -> None:
    with pytest.raises(ValueError):
        Keys(bad)
    with pytest.raises(ValueError):
        Keys("ok").trajectory(bad)


def test_config_has_explicit_endpoints_and_no_multicast_or_shm() -> None:
    conf = make_config(["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7450"], mode="client")
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7450"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    with pytest.raises(ValueError):
        make_config(["udp/127.0.0.1:7447"], [])
    with pytest.raises(ValueError):
        make_config([], [], mode="mesh")


# === Schemas: round trips ===========================================================

def _batch_messages() -> list[Any]:
    rng = np.random.default_rng(0)
    n = 4
    states = dict(maps=rng.integers(0, 0xD0, (n, 13, 13), dtype=np.uint8), gold=np.arange(n, dtype=np.float32),
                  target=rng.integers(0, 13, (n, 2), dtype=np.uint8))
    valid = np.ones((n, 10), bool)
    return [
        Positions(**states, valid=valid, policies=np.full((n, 10), 0.1, np.float32),
                  values=np.arange(n, dtype=np.float32), actions=np.arange(n, dtype=np.uint8), window=99),
        Transitions(**states, actions=np.zeros(n, np.uint8), rewards=np.ones(n, np.float32),
                    **{f"next_{k}": v for k, v in states.items()}, next_valid=valid, done=np.eye(n, dtype=bool)[0]),
        EpisodeBatch(((3, make_episode("a", 1)), (7, make_episode("a", 2))), newest=9),
        SampleRequest(256), EpisodesRequest(after=5, limit=50),
    ]


ROUND_TRIPS = [
    make_episode("actor-1", 1, moves=30),
    make_episode("actor-1", 2, moves=1, agent="dqn", terminal=False),
    Episode(**{**make_episode("actor-1", 3, moves=4).__dict__, "seed": 2**64 - 1}),
    Ack("actor-1", ("actor-1.x.1", "actor-1.x.2"), "replay-0"),
    Weights(12, "0123abcd", (np.ones((3, 3, 8, 16), np.float32), np.zeros(16, np.float32), np.arange(3)),
            episodes=150, train_time=3600.5, signature=bytes(range(64))),
    Metrics("learner", "0", {"losses/value": 0.5, "steps": 10.0}, 1.7e9),
    EvalResult(version=4, mean_return=31.5, episodes=20, wall_time=12.0, train_time=7200.0),
    StoredPositionsRequest(64),
    StoredPositions(("actor-1.t.1", "actor-1.t.2"), np.array([0, 3], np.int32), (2**64 - 1, 5),
                    np.array([1, 0, 8], np.uint8), np.zeros((2, 13, 13), np.uint8), np.array([30, 12.5], np.float32),
                    np.array([[6, 6], [5, 7]], np.uint8)),
    Reanalysed("actor-1", 7, ("actor-1.t.1",), np.array([4], np.int32),
               np.array([[0.5, 0.25, 0.25, 0, 0, 0, 0, 0, 0, 0]], np.float32), np.array([41.5], np.float32)),
    *_batch_messages(),
]


@pytest.mark.parametrize("message", ROUND_TRIPS, ids=lambda m: type(m).__name__)
def test_every_message_survives_a_round_trip(message: Any) -> None:
    payload = encode(message)
    assert decode(payload, type(message)) == message


def test_dqn_episodes_may_carry_no_policy() -> None:
    ep = make_episode("a", 1, agent="dqn")
    ep = Episode(**{**ep.__dict__, "policies": np.zeros_like(ep.policies)})
    assert decode(encode(ep), Episode) == ep


def test_episode_tensor_matches_the_simulator_encoding() -> None:
    ep = make_episode("a", 5, moves=8)
    tensor = encode_states(ep.maps, ep.gold, ep.target)
    for t in range(ep.moves + 1):
        raw = encode_observation(0.0, float(ep.gold[t]), tuple(ep.target[t]), ep.valid[t], ep.maps[t])
        np.testing.assert_array_equal(tensor[t], to_tensor(decode_observation(raw)))


def test_returns_to_go_sum_the_remaining_rewards() -> None:
    ep = make_episode("a", 1, moves=5)
    np.testing.assert_allclose(ep.returns_to_go(), [4.5, 3.5, 2.5, 1.5, 0.5])


# === Schemas: rejections ============================================================

def _mutated(mutate: Callable[[dict[str, Any]], None], message: Any = None) -> bytes:
    doc = msgpack.unpackb(encode(message or make_episode("a", 1, moves=6)))
    mutate(doc)
    return msgpack.packb(doc, use_bin_type=True)


def test_an_eval_result_sent_before_std_return_existed_still_decodes() -> None:
    older = _mutated(lambda d: d.pop("std_return"), EvalResult(1, 30.0, 50, 4.0, 60.0, std_return=2.5))
    assert decode(older, EvalResult) == EvalResult(1, 30.0, 50, 4.0, 60.0, std_return=None)
    assert decode(encode(EvalResult(1, 30.0, 50, 4.0, 60.0, std_return=2.5)), EvalResult).std_return == 2.5


def _array(doc: dict[str, Any], name: str, a: np.ndarray) -> None:
    doc[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _set_item(doc: dict[str, Any], name: str, index: Any, value: Any) -> None:
    spec = doc[name]
    a = np.frombuffer(spec["data"], dtype=spec["dtype"]).reshape(spec["shape"]).copy()
    a[index] = value
    _array(doc, name, a)


MALFORMED: list[tuple[str, Callable[[dict[str, Any]], None], str]] = [
    ("wrong version", lambda d: d.update(schema=1), "version"),
    ("no version", lambda d: d.pop("schema"), "version"),
    ("wrong type tag", lambda d: d.update(type="ack"), "type"),
    ("missing field", lambda d: d.pop("rewards"), "missing_field"),
    ("unknown field", lambda d: d.update(extra=1), "unknown_field"),
    ("float maps", lambda d: _array(d, "maps", np.zeros((7, 13, 13), np.float32)), "dtype"),
    ("big-endian gold", lambda d: _array(d, "gold", np.zeros(7, ">f4")), "dtype"),
    ("9 actions per policy", lambda d: _array(d, "policies", np.zeros((6, 9), np.float32)), "shape"),
    ("T gold for T+1 states", lambda d: _array(d, "gold", np.zeros(6, np.float32)), "shape"),
    ("data shorter than shape", lambda d: d["rewards"].update(data=b"\0" * 8), "shape"),
    ("negative shape", lambda d: d["rewards"].update(shape=[-6]), "shape"),
    ("array not a map", lambda d: d.update(actions=[1, 2, 3]), "field_type"),
    ("terminal as int", lambda d: d.update(terminal=1), "field_type"),
    ("version as str", lambda d: d.update(weights_version="3"), "field_type"),
    ("negative weights version", lambda d: d.update(weights_version=-1), "range"),
    ("unknown agent", lambda d: d.update(agent="ppo"), "range"),
    ("id with a slash", lambda d: d.update(id="../etc"), "range"),
    ("target off the map", lambda d: _set_item(d, "target", (0, 0), 13), "range"),
    ("no such building", lambda d: _set_item(d, "maps", (0, 0, 0), 0xD0), "range"),
    ("NaN reward", lambda d: _set_item(d, "rewards", 0, np.nan), "range"),
    ("negative gold", lambda d: _set_item(d, "gold", 0, -1.0), "range"),
    ("boolean byte 2", lambda d: d["valid"].update(data=b"\2" * 70), "range"),
    ("invalid action played", lambda d: (_set_item(d, "valid", (0, slice(None)), False),
                                         _set_item(d, "valid", (0, 0), True), _set_item(d, "actions", 0, 9),
                                         _set_item(d, "policies", (0, slice(None)), 0.0),
                                         _set_item(d, "policies", (0, 0), 1.0)), "inconsistent"),
    ("policy off the valid actions", lambda d: (_set_item(d, "valid", (1, 5), False),
                                                _set_item(d, "policies", (1, 5), 0.5)), "inconsistent"),
    ("policy not normalised", lambda d: _set_item(d, "policies", 2, 0.0), "inconsistent"),
    ("return != sum of rewards", lambda d: d.update(total_return=99.0), "inconsistent"),
    ("too many timing entries", lambda d: d.update(timing={f"t{i}": 1.0 for i in range(33)}), "range"),
]


@pytest.mark.parametrize("mutate,reason", [(m, r) for _, m, r in MALFORMED], ids=[n for n, _, _ in MALFORMED])
def test_malformed_episodes_are_rejected_with_a_reason(mutate: Callable[[dict[str, Any]], None], reason: str) -> None:
    with pytest.raises(SchemaError) as info:
        decode(_mutated(mutate), Episode)
    assert info.value.reason == reason, str(info.value)


NOT_MESSAGES = [
    ("empty", b"", "not_msgpack"),
    ("invalid msgpack byte", b"\xc1", "not_msgpack"),
    ("truncated", encode(make_episode("a", 1))[:-10], "not_msgpack"),
    ("trailing bytes", encode(make_episode("a", 1)) + b"\0", "not_msgpack"),
    ("pickle", pickle.dumps({"schema": 1, "type": "episode"}), "not_msgpack"),
    ("pickle protocol 0", pickle.dumps([1, 2], protocol=0), "not_msgpack"),
    ("a list", msgpack.packb([1, 2, 3]), "not_a_map"),
    ("int map keys", msgpack.packb({1: 2}), "not_msgpack"),
    ("extension type", msgpack.packb({"schema": msgpack.ExtType(5, b"x")}), "not_msgpack"),
    ("text", "hello".encode(), "not_msgpack"),
]


@pytest.mark.parametrize("payload,reason", [(p, r) for _, p, r in NOT_MESSAGES], ids=[n for n, _, _ in NOT_MESSAGES])
def test_payloads_that_are_not_messages_are_rejected(payload: bytes, reason: str) -> None:
    with pytest.raises(SchemaError) as info:
        decode(payload, Episode)
    assert info.value.reason == reason, str(info.value)


def test_oversized_payloads_are_rejected_before_parsing() -> None:
    payload = encode(make_episode("a", 1, moves=50))
    assert decode(payload, Episode, max_size=len(payload)).moves == 50
    with pytest.raises(SchemaError) as info:
        decode(payload, Episode, max_size=len(payload) - 1)
    assert info.value.reason == "oversized"


def test_other_messages_validate_their_fields() -> None:
    nan_weights = Weights(1, "f", (np.array([1.0, np.nan], np.float32),))
    cases = [
        (encode(nan_weights), Weights, "range"),
        (_mutated(lambda d: d.update(fingerprint="bad fingerprint!"), nan_weights), Weights, "range"),
        (_mutated(lambda d: d["arrays"][0].update(dtype="|O"), nan_weights), Weights, "dtype"),
        (_mutated(lambda d: d.update(episode_ids=["ok", "no/slash"]), Ack("a", ("x",), "r")), Ack, "range"),
        (_mutated(lambda d: d.update(values={"bad name!": 1.0}), Metrics("c", "i", {}, 0.0)), Metrics, "range"),
        (_mutated(lambda d: d.pop("train_time"), Weights(1, "f", ())), Weights, "missing_field"),
        (_mutated(lambda d: d.update(episodes=-1), Weights(1, "f", ())), Weights, "range"),
        (_mutated(lambda d: d.update(episodes=0), EvalResult(1, 2.0, 3, 4.0)), EvalResult, "range"),
        (_mutated(lambda d: d.pop("train_time"), EvalResult(1, 2.0, 3, 4.0)), EvalResult, "missing_field"),
        (_mutated(lambda d: d.update(n=0), SampleRequest(1)), SampleRequest, "range"),
        (_mutated(lambda d: d.update(n=1 << 20), SampleRequest(1)), SampleRequest, "range"),
    ]
    for payload, kind, reason in cases:
        with pytest.raises(SchemaError) as info:
            decode(payload, kind)
        assert info.value.reason == reason, str(info.value)


def test_weights_carry_a_checksum_that_every_decode_verifies() -> None:
    weights = Weights(3, "fp", (np.arange(6, dtype=np.float32).reshape(2, 3), np.ones(4, np.float32)),
                      learner="learner-0.abc", boot=2)
    assert decode(encode(weights), Weights) == weights

    def flip_a_byte(d: dict[str, Any]) -> None:
        data = bytearray(d["arrays"][1]["data"])
        data[5] ^= 0x01
        d["arrays"][1]["data"] = bytes(data)

    for mutate, reason in ((flip_a_byte, "checksum"),
                           (lambda d: d["arrays"].reverse(), "checksum"),
                           (lambda d: d["arrays"][0].update(shape=[3, 2]), "checksum"),
                           (lambda d: d.update(checksum="0" * 32), "checksum"),
                           (lambda d: d.update(version=1_000_000), "checksum"),
                           (lambda d: d.update(boot=3), "checksum"),
                           (lambda d: d.pop("checksum"), "missing_field"),
                           (lambda d: d.update(learner="no/slash"), "range")):
        with pytest.raises(SchemaError) as info:
            decode(_mutated(mutate, weights), Weights)
        assert info.value.reason == reason, str(info.value)


def test_decoded_arrays_are_read_only() -> None:
    ep = decode(encode(make_episode("a", 1)), Episode)
    with pytest.raises(ValueError):
        ep.rewards[0] = 5.0


# === Real sessions ==================================================================

@pytest.fixture
def peer_and_client() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A peer listening on a free port and a client connected to it, as in the tests of
    zenoh's examples: explicit tcp endpoints on 127.0.0.1, multicast scouting off."""
    port = free_port()
    with zenoh.open(make_config([], [endpoint(port)], "peer")) as server:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as client:
            yield server, client


def test_block_delivers_every_message_of_a_fast_publisher(peer_and_client) -> None:
    server, client = peer_and_client
    got: list[int] = []
    done = threading.Event()

    def slow(sample: zenoh.Sample) -> None:
        time.sleep(0.0002)  # a consumer slower than the publisher
        got.append(len(payload_of(sample)))
        if len(got) == 1000:
            done.set()

    sub = server.declare_subscriber("t/fast/*", slow)
    time.sleep(0.3)  # declarations propagate
    pub = reliable_publisher(client, "t/fast/x")
    for _ in range(1000):
        pub.put(b"x" * 20_000)
    assert done.wait(20), f"only {len(got)} of 1000 arrived"
    pub.undeclare()
    sub.undeclare()


def test_query_returns_a_reply_or_raises_bus_error(peer_and_client) -> None:
    server, client = peer_and_client
    latest: list[bytes] = []
    q = serve_latest(server, "t/latest", lambda: latest[-1] if latest else None)
    time.sleep(0.3)
    with pytest.raises(BusError, match="^empty:"):
        query(client, "t/latest", b"", timeout=5)
    latest.append(b"v1")
    assert query(client, "t/latest", b"", timeout=5) == b"v1"
    with pytest.raises(BusError, match="no reply"):
        query(client, "t/nobody", b"", timeout=0.5)
    q.undeclare()


def _maps_dev_shm(pid: int) -> bool:
    return "/dev/shm/" in Path(f"/proc/{pid}/maps").read_text()


def test_router_process_routes_between_clients_and_stops_on_sigterm(tmp_path: Path) -> None:
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as a, \
                zenoh.open(make_config([endpoint(port)], [], "client")) as b:
            got: list[bytes] = []
            sub = a.declare_subscriber("t/r/*", lambda s: got.append(payload_of(s)))
            time.sleep(0.3)
            pub = reliable_publisher(b, "t/r/x")
            for i in range(200):
                pub.put(str(i).encode())
            wait_until(lambda: len(got) == 200, 10, "200 messages through the router")
            assert got == [str(i).encode() for i in range(200)]  # one publisher: in order
            put_lossy(b, "t/r/y", b"lossy")
            wait_until(lambda: len(got) == 201, 5, "a lossy put")
            pub.undeclare()
            sub.undeclare()
        assert not _maps_dev_shm(router.pid), "shared memory must be off"
    finally:
        t0 = time.monotonic()
        rc = stop(router)
    assert rc == 0, (tmp_path / "router.log").read_text()
    assert time.monotonic() - t0 < 5


def test_weights_of_the_real_size_arrive_intact_and_latest_is_served(peer_and_client) -> None:
    server, client = peer_and_client
    keys = Keys("w")
    rng = np.random.default_rng(0)
    # about the default network: 274,827 float32 parameters in a few dozen arrays
    arrays = tuple(rng.standard_normal(s).astype(np.float32) for s in [(3, 3, 8, 16)] + [(3, 3, 16, 16)] * 18
                   + [(3, 3, 32, 32)] * 6 + [(3, 3, 64, 64)] * 6 + [(64, 10), (10,)])
    versions = [Weights(v, "fp16chars0000000", arrays) for v in range(5)]
    got: list[Weights] = []
    newest: list[bytes] = []
    sub = client.declare_subscriber(keys.weights, lambda s: got.append(decode(payload_of(s), Weights)))
    q = serve_latest(server, keys.weights_latest, lambda: newest[-1] if newest else None)
    time.sleep(0.3)
    pub = reliable_publisher(server, keys.weights)
    for w in versions:
        newest.append(encode(w))
        pub.put(newest[-1])
    wait_until(lambda: len(got) == 5, 10, "5 weights versions")
    assert [w.version for w in got] == [0, 1, 2, 3, 4] and got[-1] == versions[-1]
    assert decode(query(client, keys.weights_latest, b"", timeout=5), Weights).version == 4
    pub.undeclare()
    q.undeclare()
    sub.undeclare()


def test_a_weights_feed_follows_one_learner_and_refuses_another(peer_and_client) -> None:
    """One absurd version number from another learner (a second learner on the run, a forgery)
    must not capture the feed: versions count within the identity it follows."""
    server, client = peer_and_client
    feed = WeightsFeed(client, Keys("feed"))
    try:
        feed.offer(Weights(5, "fp", (), learner="learner-0.aaaa", boot=1))
        feed.offer(Weights(1_000_000, "fp", (), learner="intruder.bbbb", boot=1))
        assert feed.take().version == 5
        feed.offer(Weights(6, "fp", (), learner="learner-0.aaaa", boot=2))  # a restart of the same learner
        feed.offer(Weights(1_000_001, "fp", (), learner="intruder.bbbb", boot=1))
        assert feed.take().version == 6 and feed.take() is None
        assert feed.learner == "learner-0.aaaa" and feed.refused == {"intruder.bbbb": 2}
        # A learner that lost its checkpoints starts as a new identity: followed only once the
        # old one has been silent for the timeout, numbering afresh.
        now = [0.0]
        quiet = WeightsFeed(client, Keys("quiet"), follow_timeout_s=60.0, clock=lambda: now[0])
        quiet.offer(Weights(40, "fp", (), learner="old.1", boot=1))
        assert quiet.take().version == 40
        now[0] = 59.0
        quiet.offer(Weights(0, "fp", (), learner="new.2", boot=1))
        assert quiet.take() is None and quiet.learner == "old.1"
        now[0] = 61.0
        quiet.offer(Weights(1, "fp", (), learner="new.2", boot=1))
        assert quiet.learner == "new.2" and quiet.take().version == 1
        quiet.close()
        good = encode(Weights(7, "fp", (np.ones(3, np.float32),), learner="learner-0.aaaa", boot=2))
        corrupt = good.replace(np.ones(3, np.float32).tobytes(), np.zeros(3, np.float32).tobytes())
        time.sleep(0.5)  # the feed's subscription reaches the peer
        server.put(Keys("feed").weights, corrupt)  # a corrupted copy on the bus: counted, never kept
        wait_until(lambda: feed.invalid == {"checksum": 1}, 10, "the corrupted weights to be counted")
        assert feed.take() is None
    finally:
        feed.close()


def test_process_values_count_cpu_memory_and_the_data_directories_on_disk(tmp_path) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "one").write_bytes(b"x" * 300_000)
    (tmp_path / "a" / "b" / "two").write_bytes(b"y" * 224_288)
    values = process_values(data=(tmp_path / "a", None, tmp_path / "missing"))
    assert values["process/disk_mb"] == pytest.approx(524_288 / 2**20)  # 0.5 MB: both files, nothing else
    assert values["process/cpu_s"] > 0 and 10 < values["process/rss_mb"] < 100_000
    assert "process/disk_mb" not in process_values() and "process/children_cpu_s" not in process_values()


def test_the_router_holds_as_many_sessions_as_it_is_told(tmp_path: Path) -> None:
    """zenoh's own limit is 1,000 sessions, below a few hundred actors and their tools (the
    capacity bench stopped there): `tat router --max-sessions` sets it, and a router told 3
    lets a fourth client in only once one of the three has gone."""
    from tat.router import MAX_SESSIONS, raise_open_file_limit

    assert build_parser({}).parse_args(["router"]).max_sessions == MAX_SESSIONS >= 4096
    assert raise_open_file_limit(256) >= 256
    port = free_port()
    proc = tat_process(["router", "--listen", endpoint(port), "--max-sessions", "3"], tmp_path / "router.log")
    try:
        wait_until(lambda: port_open(port) or proc.poll() is not None, 30, "the router to listen")

        def client() -> zenoh.Session:
            config = make_config([endpoint(port)], [], mode="client")
            config.insert_json5("connect/timeout_ms", "3000")
            return zenoh.open(config)

        held = [client() for _ in range(3)]
        with pytest.raises(zenoh.ZError):
            client()
        held.pop().close()
        deadline = time.monotonic() + 10
        while True:  # the router frees the slot once it has seen the close
            try:
                held.append(client())
                break
            except zenoh.ZError:
                assert time.monotonic() < deadline, "no session after one closed"
                time.sleep(0.2)
        for session in held:
            session.close()
    finally:
        assert stop(proc) == 0
