"""Signed weights (`tat.bus.signing`): the key pair, made once and kept; a signature that holds
for its own message only; and the attack of issue 27 on a real zenoh bus: a forged `Weights`
with a valid checksum, the real learner's identity and version 2**53. Without the learner's
public key a feed takes it and then refuses every real version (pinned); with it, the forgery
is refused before it counts for anything and the next real version is taken. A real actor
process sent weights of an unknown architecture goes on and plays the next version, and a
learner without --signing-key signs with a pair of its checkpoint folder."""
from __future__ import annotations

import logging
import stat
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from support.bus import endpoint, free_port, start_router, stop, tat_process, wait_until
from tat.bus.schemas import MAX_VERSION, Metrics, SchemaError, Weights, decode, encode
from tat.bus.session import Keys, make_config, payload_of, reliable_publisher, serve_latest
from tat.bus.signing import KeyFiles, Signer, SigningError, Verifier, make_pair
from tat.net.weights import WeightsFeed

pytestmark = pytest.mark.timeout(60)

IDENTITY = "learner-0.0123456789ab"


def snapshot(version: int, fingerprint: str = "fp", learner: str = IDENTITY) -> Weights:
    return Weights(version, fingerprint, (np.arange(4, dtype=np.float32) + version,), episodes=version,
                   train_time=60.0, learner=learner, boot=1)


# === Keys and signatures =============================================================

def test_a_key_pair_is_made_once_and_kept(tmp_path: Path) -> None:
    files = make_pair(tmp_path / "keys")
    assert stat.S_IMODE(files.private.stat().st_mode) == 0o600
    assert stat.S_IMODE(files.public.stat().st_mode) == 0o644
    private, public = files.private.read_bytes(), files.public.read_bytes()
    assert private.startswith(b"-----BEGIN PRIVATE KEY-----") and public.startswith(b"-----BEGIN PUBLIC KEY-----")
    again = make_pair(tmp_path / "keys")  # a resumed run, a restarted learner
    assert (again.private.read_bytes(), again.public.read_bytes()) == (private, public)
    files.public.unlink()
    assert make_pair(files.directory).public.read_bytes() == public  # written again from the private key
    files.public.write_bytes(make_pair(tmp_path / "other").public.read_bytes())
    assert make_pair(files.directory).public.read_bytes() == public  # a stale one too
    assert Signer.load(files.private).public_pem() == public


def test_a_signature_holds_for_its_own_message_only(tmp_path: Path) -> None:
    files, other = make_pair(tmp_path / "a"), make_pair(tmp_path / "b")
    signer, verifier = Signer.load(files.private), Verifier.load(files.public)
    signed = signer.signed(snapshot(7))
    back = decode(encode(signed), Weights)
    assert back == signed and len(back.signature or b"") == 64 and verifier.verify(back)
    assert not Verifier.load(other.public).verify(back)  # another key's
    assert not verifier.verify(replace(back, signature=None))  # unsigned
    for change in ({"version": MAX_VERSION}, {"learner": "intruder.1"}, {"boot": 2}, {"episodes": 8},
                   {"arrays": (np.zeros(4, np.float32),)}):
        assert not verifier.verify(replace(back, **change)), change  # the signature of other fields
    flipped = bytearray(back.signature or b"")
    flipped[10] ^= 0x01
    assert not verifier.verify(replace(back, signature=bytes(flipped)))


def test_the_signature_is_an_optional_field_of_64_bytes(tmp_path: Path) -> None:
    """Optional, so that the schema version stays (a replay keeps its stored episodes) and an
    unsigned snapshot still decodes; a present one must be 64 bytes of bin."""
    unsigned = snapshot(3)
    assert "signature" not in msgpack.unpackb(encode(unsigned)) and decode(encode(unsigned), Weights) == unsigned
    doc = msgpack.unpackb(encode(Signer.load(make_pair(tmp_path).private).signed(unsigned)))
    for value, reason in ((b"x" * 63, "range"), (b"x" * 65, "range"), ("x" * 64, "field_type")):
        with pytest.raises(SchemaError) as info:
            decode(msgpack.packb({**doc, "signature": value}, use_bin_type=True), Weights)
        assert info.value.reason == reason


def test_a_key_file_of_the_wrong_kind_is_refused_in_one_line(tmp_path: Path) -> None:
    files = make_pair(tmp_path)
    with pytest.raises(SigningError, match="no PEM public key"):
        Verifier.load(files.private)
    with pytest.raises(SigningError, match="no unencrypted PEM private key"):
        Signer.load(files.public)
    with pytest.raises(SigningError, match="cannot read the weights key"):
        Verifier.load(tmp_path / "missing.pub")


# === The forgery on a real bus ==========================================================

@pytest.fixture
def bus() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A peer (the learner, and an attacker beside it) and a client (the consumer) on loopback."""
    port = free_port()
    with zenoh.open(make_config([], [endpoint(port)], "peer")) as server:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as client:
            yield server, client


def test_a_forged_weights_is_refused_and_the_next_real_version_taken(bus, tmp_path: Path, caplog) -> None:
    server, client = bus
    caplog.set_level(logging.WARNING, logger="tat.net.weights")
    keys = Keys("forge")
    learner = Signer.load(make_pair(tmp_path / "keys").private)
    intruder = Signer.load(make_pair(tmp_path / "intruder").private)
    forged = snapshot(MAX_VERSION)  # a valid checksum, the real learner's identity, the largest version
    checked = WeightsFeed(client, keys, verifier=Verifier.load(tmp_path / "keys" / "weights.pub"))
    unchecked = WeightsFeed(client, keys)  # as every consumer was before signing
    try:
        time.sleep(0.5)  # the subscriptions reach the peer
        pub = reliable_publisher(server, keys.weights)
        pub.put(encode(learner.signed(snapshot(1))))
        wait_until(lambda: checked.newest_seen == 1 == unchecked.newest_seen, 10, "version 1")
        assert checked.take().version == 1 and unchecked.take().version == 1
        for w in (forged, intruder.signed(forged), replace(forged, signature=bytes(64))):
            server.put(keys.weights, encode(w))  # another publisher on the weights key
        wait_until(lambda: checked.invalid.get("signature") == 3, 10, "the three forgeries to be refused")
        assert checked.take() is None and checked.newest_seen == 1 and checked.learner == IDENTITY
        pub.put(encode(learner.signed(snapshot(2))))
        wait_until(lambda: checked.newest_seen == 2, 10, "version 2")
        assert checked.take().version == 2
        # The attack: without the key the forgery is taken, and no real version is ever again.
        assert unchecked.take().version == MAX_VERSION
        pub.put(encode(learner.signed(snapshot(3))))
        wait_until(lambda: checked.newest_seen == 3, 10, "version 3")
        time.sleep(0.2)
        assert unchecked.take() is None and unchecked.invalid == {}
        # A forger answering weights/latest is refused the same way.
        latest = serve_latest(server, keys.weights_latest, lambda: encode(forged))
        time.sleep(0.3)
        checked.ask_latest()
        assert checked.invalid == {"signature": 4} and checked.take().version == 3
        latest.undeclare()
        pub.undeclare()
    finally:
        checked.close()
        unchecked.close()
    logged = [r for r in caplog.records if "refusals for 'signature'" in r.getMessage()]
    assert len(logged) == 1 and "v9007199254740992" in logged[0].getMessage()  # once per reason


# === A real actor, and the learner's own key ===========================================

def tiny_weights(version: int) -> Weights:
    import keras

    from tat.learner.config import network_config
    from tat.net.network import build_model, get_weights

    keras.utils.set_random_seed(version)
    config = network_config("tiny", "expire")
    w = get_weights(build_model(config), config, version)
    return Weights(w.version, w.fingerprint, w.arrays, learner=IDENTITY, boot=1)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_an_actor_refuses_forged_and_unknown_weights_and_plays_the_next_version(tmp_path: Path,
                                                                                 server_binary: Path) -> None:
    """`tat actor --weights-key`: a forged 2**53, then a signed snapshot of an architecture it
    does not know (which used to end the process: WeightsMismatch), then the real version 2."""
    port = free_port()
    router = start_router(port, tmp_path / "router.log")
    keys, log = Keys("fp"), tmp_path / "actor.log"
    files = make_pair(tmp_path / "keys")
    learner = Signer.load(files.private)
    actor = tat_process(["actor", "--connect", endpoint(port), "--run", "fp", "--id", "a1", "--games", "1",
                         "--nodes", "2", "--max-time", "5", "--seed", "1", "--heartbeat", "1",
                         "--spool", str(tmp_path / "spool"), "--weights-key", str(files.public)], log)
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as session:
            beats: list[Metrics] = []
            sub = session.declare_subscriber(keys.metrics("actor", "a1"),
                                             lambda s: beats.append(decode(payload_of(s), Metrics)))
            latest: list[bytes] = []
            queryable = serve_latest(session, keys.weights_latest, lambda: latest[-1] if latest else None)
            pub = reliable_publisher(session, keys.weights)

            def publish(w: Weights) -> None:
                latest.append(encode(w))
                pub.put(latest[-1])

            wait_until(lambda: "waiting for weights" in log.read_text() or actor.poll() is not None, 60,
                       "the actor to wait for weights")
            publish(snapshot(MAX_VERSION))
            wait_until(lambda: "refusals for 'signature'" in log.read_text() or actor.poll() is not None, 20,
                       "the forgery to be refused")
            publish(learner.signed(snapshot(1, fingerprint="not-a-preset")))
            wait_until(lambda: "refusals for 'fingerprint'" in log.read_text() or actor.poll() is not None, 60,
                       "the unknown architecture to be refused")
            assert actor.poll() is None, log.read_text()
            publish(learner.signed(tiny_weights(2)))
            wait_until(lambda: any(b.values["actor/weights_version"] == 2 for b in beats) or actor.poll() is not None,
                       60, "the actor to play version 2")
            assert actor.poll() is None, log.read_text()
            assert beats[-1].values["actor/weights_invalid"] == 2.0  # one of each
            queryable.undeclare()
            pub.undeclare()
            sub.undeclare()
    finally:
        code = stop(actor, timeout=30)
        stop(router)
    assert code == 0, log.read_text()
    text = log.read_text()
    assert text.count("refusals for 'signature'") == 1 and "Traceback" not in text


@pytest.mark.slow
def test_a_learner_without_a_signing_key_signs_with_its_own_pair(tmp_path: Path) -> None:
    from tat.learner.config import LearnerConfig
    from tat.learner.service import open_signer

    config = LearnerConfig(checkpoint_dir=tmp_path / "ckpt")
    signer = open_signer(config)
    assert signer is not None
    own = KeyFiles(tmp_path / "ckpt")
    assert Verifier.load(own.public).verify(signer.signed(snapshot(1)))
    restarted = open_signer(config)
    assert restarted is not None and restarted.public_pem() == signer.public_pem()  # a restart keeps it
    given = make_pair(tmp_path / "run")
    chosen = open_signer(replace(config, signing_key=given.private))
    assert chosen is not None and chosen.public_pem() == given.public.read_bytes()
    assert open_signer(LearnerConfig()) is None  # nowhere to keep a key: unsigned, with a warning
    with pytest.raises(SigningError, match="cannot read the signing key"):
        open_signer(LearnerConfig(signing_key=tmp_path / "missing.key"))


def test_a_taken_snapshot_refused_as_unusable_does_not_shut_out_later_versions(bus) -> None:
    """A consumer that took a snapshot it cannot load (an unknown architecture, of a huge
    version) refuses it (`reject`), and the real versions after it are still taken."""
    _, client = bus
    feed = WeightsFeed(client, Keys("sign"))
    try:
        feed.offer(snapshot(2**40, fingerprint="unknown"))
        huge = feed.take()
        assert huge is not None and huge.version == 2**40
        feed.reject(huge, "fingerprint", "not loadable")
        feed.offer(snapshot(3))
        taken = feed.take()
        assert taken is not None and taken.version == 3 and feed.invalid == {"fingerprint": 1}
    finally:
        feed.close()
