"""The actor's outbox: every episode is on disk until the replay acknowledges it.

    send(episode): write <dir>/<id>.episode atomically (`write_atomically`: tmp file, fsync,
                   rename, fsync dir), then publish it
    Ack(ids)     : delete those files
    finished.ledger: one line per episode ever spooled, kept (the books `tat chaos` checks)
    resend_due() : publish again every file older than `retry_after` without an ack

So an episode survives a crash of the actor (it is resent from the spool at start), of the
replay or of the router (it is resent until acked), and a lost ack costs one resend: the
replay deduplicates by episode id, which is why ids must be unique over the run
(`new_id()`: actor, a boot token, a sequence number).

The spool is bounded: with `max_pending` episodes unacknowledged (the replay away for long)
or a disk that is full or read-only, `send` waits - resending what is due, so that acks can
come - and self-play pauses with it; nothing is ever dropped. Each pause is logged once.

Publishing never happens under the lock that the ack callback takes: the ack arrives on a
zenoh thread, and a publish blocked by back-pressure must not keep it waiting.
"""
from __future__ import annotations

import errno
import fcntl
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tat.bus.lifecycle import TMP_PREFIX, write_atomically
from tat.bus.schemas import Ack, Episode, SchemaError, decode, encode
from tat.bus.session import Keys, payload_of, reliable_publisher
from tat.bus.wire import EPISODE_ID, NAME

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

SUFFIX = ".episode"
MAX_PENDING = 2000
"""Unacknowledged episodes after which the actor pauses (~30 kB each: ~60 MB of spool)."""
LEDGER = "finished.ledger"
"""In the spool directory: one line per episode ever spooled (`Spool.finished`)."""
NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)
"""A write that fails with one of these waits for room; any other error is raised."""


class Spool:
    """A directory of encoded episodes keyed by id; writes are atomic and durable.

    `owned`: this process holds the spool (`claim_spool`), so a temporary file in it is a
    write cut short by a crash of an earlier owner, and is removed. Anyone else (a reader
    counting the books while the actor runs) leaves them alone: one may be the owner's write
    in flight, and removing it made that write fail at its rename."""

    def __init__(self, directory: Path, owned: bool = False) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._ledger_failed = False
        if owned:
            for stale in self.directory.glob(TMP_PREFIX + "*"):
                stale.unlink(missing_ok=True)

    def path(self, episode_id: str) -> Path:
        if not EPISODE_ID.fullmatch(episode_id):
            raise ValueError(f"episode id {episode_id!r} must match {EPISODE_ID.pattern}")
        return self.directory / (episode_id + SUFFIX)

    def write(self, episode_id: str, payload: bytes) -> None:
        """Store `payload` under `episode_id`; when this returns it survives a crash or a power
        cut (file and rename synced), so it may be published: the replay's ack deletes it."""
        write_atomically(self.path(episode_id), payload)
        self._note_finished(episode_id)

    def _note_finished(self, episode_id: str) -> None:
        """Append the id to the ledger: the books of every episode this actor finished, which
        `tat chaos` holds against the replay's store. Written after the episode is durable, so
        the ledger never names an episode that a crash could lose; one append without fsync
        (a completed write survives the process). A ledger that cannot be written costs the
        books a line, never the episode."""
        try:
            fd = os.open(self.directory / LEDGER, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, f"{episode_id}\n".encode())
            finally:
                os.close(fd)
        except OSError as exc:
            if not self._ledger_failed:
                log.warning("cannot append to %s (%s): the books miss episodes from here on",
                            self.directory / LEDGER, exc.strerror or exc)
            self._ledger_failed = True

    def finished(self) -> list[str]:
        """Every episode id the ledger holds, in the order they were spooled."""
        try:
            return (self.directory / LEDGER).read_text().split()
        except FileNotFoundError:
            return []

    def read(self, episode_id: str) -> bytes | None:
        """The payload, or None if it is gone (acknowledged meanwhile)."""
        try:
            return self.path(episode_id).read_bytes()
        except FileNotFoundError:
            return None

    def remove(self, episode_id: str) -> bool:
        """Delete an episode; False if it was not there."""
        try:
            self.path(episode_id).unlink()
            return True
        except FileNotFoundError:
            return False

    def ids(self) -> list[str]:
        """Ids of the stored episodes, oldest first."""
        entries = []
        for p in self.directory.glob("*" + SUFFIX):
            try:
                entries.append((p.stat().st_mtime_ns, p.name[: -len(SUFFIX)]))
            except FileNotFoundError:
                continue
        return [name for _, name in sorted(entries)]

    def __len__(self) -> int:
        return len(self.ids())


OWNER_LOCK = "owner.lock"
"""In a spool directory: flock-ed by the actor process that uses it, for as long as it runs."""
NAMED = "named"
"""In a spool directory: its actor was given its id (`--id`), so it comes back for it; an
actor without an id never takes this spool over, even while its owner is down (restarting)."""


class SpoolBusy(RuntimeError):
    """The spool of the asked-for actor id is held by another live process."""


@dataclass(frozen=True)
class SpoolClaim:
    """An actor's hold on one spool directory, and so on its id, while the process lives
    (the lock goes with the process, however it ends)."""

    actor_id: str
    directory: Path
    fd: int


def _try_lock(directory: Path) -> int | None:
    directory.mkdir(parents=True, exist_ok=True)
    fd = os.open(directory / OWNER_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def claim_spool(root: Path, actor_id: str | None, new_id: Callable[[], str]) -> SpoolClaim:
    """The spool directory `root/<id>` this actor process will use, locked.

    With an id (`tat actor --id`, as `tat run` gives): that directory, marked NAMED, or
    SpoolBusy if another live process holds it. Without: the first directory under `root`
    that no live process holds and no named actor owns (an id-less actor that died, a
    container that was recreated, with whatever it left unacknowledged), so that its id and
    its episodes live on; else a new id from `new_id`.
    Replicas sharing one spool volume (`docker compose --scale`) so never collide and never
    strand a spool. Needs a filesystem whose flock is seen by every claimant (one host)."""
    root = Path(root)
    if actor_id is not None:
        (root / actor_id).mkdir(parents=True, exist_ok=True)
        (root / actor_id / NAMED).touch()  # before the lock: an id-less actor never holds it even for a moment
        fd = _try_lock(root / actor_id)
        if fd is None:
            raise SpoolBusy(f"actor id {actor_id!r} is in use: another live process holds {root / actor_id} "
                            "(give this actor another --id, or none to take a free spool)")
        return SpoolClaim(actor_id, root / actor_id, fd)
    root.mkdir(parents=True, exist_ok=True)
    for directory in sorted(p for p in root.iterdir()
                            if p.is_dir() and NAME.fullmatch(p.name) and not (p / NAMED).exists()):
        fd = _try_lock(directory)
        if fd is not None and (directory / NAMED).exists():  # named between the look and the lock
            os.close(fd)
            continue
        if fd is not None:
            log.info("took over the free spool %s (its id and what it holds unacknowledged)", directory)
            return SpoolClaim(directory.name, directory, fd)
    fresh = new_id()
    fd = _try_lock(root / fresh)
    if fd is None:
        raise SpoolBusy(f"the new actor id {fresh!r} is already held in {root}")
    return SpoolClaim(fresh, root / fresh, fd)


def claim_pooled_spool(root: Path, pool: Sequence[str], actor_id: str | None) -> SpoolClaim:
    """The spool of an actor that logs in with one of the per-actor passwords of `pool` (ids
    in order): `actor_id`'s if given (ValueError if the pool has no password for it), else
    the first id of the pool that no live process holds, so replicas sharing one spool volume
    take one password each and a recreated container takes over a stopped one's id, password
    and unacknowledged episodes. SpoolBusy if every id is held."""
    if actor_id is not None:
        if actor_id not in pool:
            raise ValueError(f"the credentials pool has no password for actor id {actor_id!r} "
                             f"(it has {pool[0]} .. {pool[-1]}: `tat access init --actors N --keep` adds more)")
        return claim_spool(root, actor_id, lambda: actor_id)
    for candidate in pool:
        try:
            return claim_spool(root, candidate, lambda: candidate)
        except SpoolBusy:
            continue
    raise SpoolBusy(f"each of the pool's {len(pool)} actor passwords is in use by a live actor: "
                    "make more with `tat access init --actors N --keep` (docker-compose.yml: ACTOR_SLOTS)")


class SpooledSender:
    """Spool, publish, and resend episodes until acknowledged."""

    def __init__(self, spool: Spool, actor: str, publish: Callable[[bytes], None],
                 retry_after: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 max_pending: int = MAX_PENDING, wait_s: float = 1.0) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.max_pending, self.wait_s = max_pending, wait_s
        self.stop = threading.Event()
        """Set when the actor stops: a waiting `send` then gives up waiting."""
        self.paused_s = 0.0
        """Seconds `send` has waited for room so far."""
        self.while_waiting: Callable[[], None] = lambda: None
        """Called on every turn of a wait (the actor's alive file: waiting is not hanging)."""
        self.spool = spool
        self.actor = actor
        self.publish = publish
        self.retry_after = retry_after
        self.clock = clock
        self.boot = f"{int(time.time()):x}{secrets.token_hex(3)}"
        self._seq = 0
        self._lock = threading.Lock()
        # id -> time of the last publish; what is already spooled at start is due at once.
        self._sent: dict[str, float] = {i: float("-inf") for i in spool.ids()}
        self.acked = 0
        self.resent = 0
        self._latencies: list[float] = []  # publish -> ack seconds since the last take
        if self._sent:
            log.info("spool %s: %d unacknowledged episodes to resend", spool.directory, len(self._sent))

    def new_id(self) -> str:
        """A fresh episode id, unique over restarts: <actor>.<boot>.<seq>."""
        with self._lock:
            self._seq += 1
            return f"{self.actor}.{self.boot}.{self._seq}"

    @property
    def pending(self) -> int:
        """Episodes not yet acknowledged."""
        with self._lock:
            return len(self._sent)

    def send(self, episode: Episode) -> None:
        """Spool `episode` durably, then publish it. An invalid episode raises SchemaError
        here, at its source, instead of being rejected silently by the replay."""
        if episode.actor != self.actor:
            raise ValueError(f"episode of actor {episode.actor!r} sent by {self.actor!r}")
        payload = encode(episode)
        decode(payload, Episode)
        self._wait_for_room()
        self._write(episode.id, payload)
        with self._lock:
            self._sent[episode.id] = self.clock()
        self._publish(episode.id, payload)

    def _pause(self) -> None:
        self.while_waiting()
        self.resend_due()  # the replay may be back: acks make room
        self.stop.wait(self.wait_s)
        self.paused_s += self.wait_s

    def _wait_for_room(self) -> None:
        if self.pending < self.max_pending:
            return
        began = time.monotonic()
        log.warning("spool %s is full: %d episodes wait for the replay's acknowledgement; self-play pauses until "
                    "it acknowledges some (nothing is dropped)", self.spool.directory, self.pending)
        while self.pending >= self.max_pending and not self.stop.is_set():
            self._pause()
        if not self.stop.is_set():
            log.info("spool has room again after %.0f s: self-play goes on", time.monotonic() - began)

    def _write(self, episode_id: str, payload: bytes) -> None:
        warned = False
        while True:
            try:
                self.spool.write(episode_id, payload)
            except OSError as exc:
                if exc.errno not in NO_ROOM or self.stop.is_set():
                    raise
                if not warned:
                    log.error("cannot spool episode %s in %s (%s): self-play pauses until there is room (nothing is "
                              "dropped)", episode_id, self.spool.directory, exc.strerror or exc)
                    warned = True
                self._pause()
                continue
            if warned:
                log.info("the spool can be written again: self-play goes on")
            return

    def on_ack(self, ack: Ack) -> int:
        """Forget the acknowledged episodes; how many were pending."""
        if ack.actor != self.actor:
            return 0
        done = 0
        now = self.clock()
        for episode_id in ack.episode_ids:
            with self._lock:
                published = self._sent.pop(episode_id, None)
                if published is not None and published > float("-inf") and len(self._latencies) < 10_000:
                    self._latencies.append(now - published)
            if published is not None:
                self.spool.remove(episode_id)
                done += 1
        with self._lock:
            self.acked += done
        return done

    def take_latencies(self) -> list[float]:
        """Seconds from the (last) publish of each episode to its ack, for the episodes
        acknowledged since the previous call: the bus's and the replay's commit overhead."""
        with self._lock:
            out, self._latencies = self._latencies, []
        return out

    def resend_due(self, limit: int | None = None) -> int:
        """Publish again the episodes unacknowledged for `retry_after` s, oldest first."""
        now = self.clock()
        with self._lock:
            due = sorted((t, i) for i, t in self._sent.items() if now - t >= self.retry_after)
            due = due[:limit] if limit is not None else due
            for _, episode_id in due:
                self._sent[episode_id] = now
        count = 0
        for _, episode_id in due:
            payload = self.spool.read(episode_id)
            if payload is not None:  # None: acknowledged since we looked
                self._publish(episode_id, payload)
                count += 1
        self.resent += count
        return count

    def _publish(self, episode_id: str, payload: bytes) -> None:
        try:
            self.publish(payload)
        except Exception:  # session closed or the like: the spool keeps it, resend_due retries
            log.warning("publishing %s failed; will retry", episode_id, exc_info=True)


class BusSender(SpooledSender):
    """A SpooledSender wired to the bus: publishes on trajectory/<actor>, listens on ack/<actor>."""

    def __init__(self, session: zenoh.Session, keys: Keys, actor: str, spool: Spool,
                 retry_after: float = 10.0) -> None:
        self._publisher = reliable_publisher(session, keys.trajectory(actor))
        super().__init__(spool, actor, self._publisher.put, retry_after)
        self.bad_acks = 0
        self._subscriber = session.declare_subscriber(keys.ack(actor), self._on_ack_sample)

    def _on_ack_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.on_ack(decode(payload_of(sample), Ack, max_size=1 << 20))
        except SchemaError as exc:
            self.bad_acks += 1
            log.warning("ignoring a malformed ack on %s: %s", sample.key_expr, exc)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()
