"""A lean connection to one tat-server world for the search's hot path.

`tat.sim.TatClient` decodes and validates every reply into an `Observation` (~15 µs with its
numpy arrays) and polls before each read (its socket has a Python timeout). The search reads
most replies only for their key and reward, to find the known child it descends into; it
needs the valid mask only for a new node and the map only for a leaf it evaluates. So a
`TatLink` keeps each reply as raw bytes (`RawOutcome`): key, reward and flags come straight
from the header, the mask from one table row, and the network inputs of a whole batch of
leaves are built from the wire bytes in one vectorised pass (`tat.sim.observation.encode_raw`,
which validates them as strictly as `observation`, the one-reply decode: both are
`tat.sim.protocol.decode_replies`). `message_length` checks every header's framing, so a
desynchronised stream fails at once. The socket blocks without a Python timeout (no poll
per read); the kernel's SO_RCVTIMEO/SO_SNDTIMEO bound a dead server.

A `TatLink` is an `Environment` (reset/step/save/restore) and a `PipelinedEnvironment`
(`send_call` writes a call's inputs in one syscall, `recv_call` reads its replies later).
"""
from __future__ import annotations

import os
import socket
import struct
from collections import deque
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import numpy as np

from tat.actor.simulator import ACTION_CALLS, RESET, RESTORE, ROLLOUT_CALLS, SAVE, ActionRejected, Call, replies_of
from tat.sim.observation import encode_raw, to_tensor
from tat.sim.protocol import (
    FLAG_REJECTED,
    FLAG_TERMINAL,
    FLAG_TRUNCATED,
    INPUT_TERMINATE,
    MAX_MESSAGE_LEN,
    N_ACTIONS,
    Observation,
    decode_first_output,
    decode_observation,
    first_output_length,
    message_length,
    seed_input,
)

BUFFER_SIZE = 1 << 16
_REWARD = struct.Struct(">f")
_ENDED = FLAG_TERMINAL | FLAG_TRUNCATED  # a truncated episode is over too
_RESET, _SAVE, _RESTORE = bytes((RESET,)), bytes((SAVE,)), bytes((RESTORE,))
_VALID_ROWS = ((np.arange(1 << N_ACTIONS)[:, None] >> np.arange(N_ACTIONS - 1, -1, -1)) & 1).astype(bool)
"""bool[1024, 10]: the valid-action row of each mask (action a <=> bit 9 - a), read-only."""
_VALID_ROWS.flags.writeable = False


class RawOutcome:
    """One reply as the search sees it (the `Outcome` protocol), decoded on demand."""

    __slots__ = ("raw", "key", "reward", "terminal", "_encoder", "_observation")

    def __init__(self, raw: bytes, encoder: Callable[[Observation], np.ndarray]) -> None:
        self.raw = raw
        self.key = raw[4:]  # gold, target, mask, flags and map: all of the state, no reward
        self.reward: float = _REWARD.unpack_from(raw)[0]
        self.terminal = bool(raw[12] & _ENDED)
        self._encoder = encoder
        self._observation: Observation | None = None

    @property
    def valid(self) -> np.ndarray:
        raw = self.raw
        return _VALID_ROWS[raw[10] << 8 | raw[11]]

    @property
    def observation(self) -> Observation:
        """The fully decoded and validated reply (computed once)."""
        if self._observation is None:
            self._observation = decode_observation(self.raw)
        return self._observation

    def features(self) -> np.ndarray:
        return self._encoder(self.observation)

    @staticmethod
    def batch_features(outcomes: Sequence[RawOutcome]) -> np.ndarray:
        """The network inputs of many replies in one vectorised pass (`encode_raw`), equal to
        `features()` of each; other encoders than the default go one by one."""
        if all(o._encoder is to_tensor for o in outcomes):
            return encode_raw([o.raw for o in outcomes])
        return np.stack([o.features() for o in outcomes])


class TatLink:
    """One connection (one world) to a running tat-server."""

    def __init__(self, address: tuple[str, int], *, timeout: float = 10.0,
                 encoder: Callable[[Observation], np.ndarray] = to_tensor) -> None:
        self.address = address
        self.encoder = encoder
        self._buf = bytearray(BUFFER_SIZE)
        self._view = memoryview(self._buf)
        self._r = self._w = 0
        self._owed: deque[int] = deque()  # inputs per call sent and not yet read
        self._sock: socket.socket | None = socket.create_connection(address, timeout=timeout)
        try:
            self._configure(timeout)
            self._read_first_output()
        except BaseException:
            self.close()
            raise

    def _configure(self, timeout: float) -> None:
        sock = self._sock
        assert sock is not None  # connected just before, in __init__
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)  # blocking: a Python timeout would poll() before every read
        seconds = int(timeout)
        limit = struct.pack("ll", seconds, int((timeout - seconds) * 1e6))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, limit)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, limit)

    def _read_first_output(self) -> None:
        while self._w < 3:
            self._fill()
        want = first_output_length(self._buf[2])
        while self._w < want:
            self._fill()
        self.header = decode_first_output(self._view[:want])
        self._r = want

    # --- PipelinedEnvironment ---------------------------------------------------------

    def send_call(self, call: Call) -> None:
        """Write the call's inputs in one syscall; its replies are read by `recv_call`."""
        replies = replies_of(call)  # a malformed call is refused before anything is sent
        try:
            self._sock.sendall(call)  # type: ignore[union-attr]  # None once closed: see except
        except (OSError, AttributeError) as exc:
            self._broken()
            raise ConnectionError(f"sending to tat-server {self._where()} failed: {exc}") from exc
        self._owed.append(replies)

    def recv_call(self) -> RawOutcome:
        """The outcome of the oldest unanswered call's last input; every input must be accepted."""
        for _ in range(self._owed.popleft()):
            raw = self._reply()
            if raw[12] & FLAG_REJECTED:
                raise ActionRejected(f"tat-server {self._where()} rejected an input the search "
                                     "believed valid: tree and world disagree")
        return RawOutcome(raw, self.encoder)

    def recv_all(self) -> list[bytes]:
        """Every reply of the oldest unanswered call as bytes, rejected ones included (a
        rebuilt position checks its own, `tat.actor.reanalyse.rebuild`)."""
        return [self._reply() for _ in range(self._owed.popleft())]

    # --- Environment --------------------------------------------------------------------

    def reset(self) -> RawOutcome:
        return self._one(_RESET)

    def save(self) -> RawOutcome:
        return self._one(_SAVE)

    def restore(self) -> RawOutcome:
        return self._one(_RESTORE)

    def step(self, action: int) -> RawOutcome:
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action id must be 0-{N_ACTIONS - 1}, got {action}")
        return self._one(ACTION_CALLS[action])

    def rollout(self, policy: int) -> RawOutcome:
        """The current state, unchanged, with the return of a `policy` rollout as its reward."""
        return self._one(ROLLOUT_CALLS[policy])

    def seed(self, seed: int) -> RawOutcome:
        """The current state, unchanged; the connection's stream becomes `seed`'s."""
        return self._one(seed_input(seed))

    def _one(self, call: Call) -> RawOutcome:
        self.send_call(call)
        return self.recv_call()

    # --- the byte stream ------------------------------------------------------------------

    def _reply(self) -> bytes:
        """The next whole regular output as bytes (length from its header, checked)."""
        while True:
            have = self._w - self._r
            if have >= 13:
                length = message_length(self._view[: self._w], self._r)
                if length is not None and have >= length:
                    start, self._r = self._r, self._r + length
                    return bytes(self._view[start: self._r])
            self._fill()

    def _fill(self) -> None:
        """One recv_into the buffer, compacting first so that a whole message fits."""
        if self._r == self._w:
            self._r = self._w = 0
        elif BUFFER_SIZE - self._w < MAX_MESSAGE_LEN:
            rest = bytes(self._view[self._r: self._w])
            self._view[: len(rest)] = rest
            self._r, self._w = 0, len(rest)
        try:
            got = self._sock.recv_into(self._view[self._w:])  # type: ignore[union-attr]  # None once closed: see except
        except BlockingIOError:  # SO_RCVTIMEO ran out
            raise TimeoutError(f"no reply from tat-server {self._where()}") from None
        except (OSError, AttributeError) as exc:
            self._broken()
            raise ConnectionError(f"receiving from tat-server {self._where()} failed: {exc}") from exc
        if got == 0:
            self._broken()
            raise ConnectionError(f"tat-server {self._where()} closed the connection")
        self._w += got

    # --- teardown -------------------------------------------------------------------------

    def _where(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"

    def _broken(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def close(self) -> None:
        """Terminate the session (the server closes the connection) and drop the socket."""
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.sendall(bytes((INPUT_TERMINATE,)))
            except OSError:
                pass
            sock.close()
        self._owed.clear()

    def __enter__(self) -> TatLink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def open_links(address: tuple[str, int], k: int, **options: Any) -> list[TatLink]:
    """k connections - k independent worlds - to one server; all closed if one fails."""
    links: list[TatLink] = []
    try:
        for _ in range(k):
            links.append(TatLink(address, **options))
    except BaseException:
        for link in links:
            link.close()
        raise
    return links


def serve_in_batches(pid: int) -> bool:
    """Run a tat-server that shares the actor's core as SCHED_BATCH; False if not allowed.

    A normal server preempts the actor on every write it is woken by (two context switches
    per call); a batch one is not allowed to preempt on wake-up, so it runs when the actor
    blocks on its first read and then serves all of the stage's calls at once. Measured on
    one core with 64 games: a write drops from ~6 us to ~2 us (docs/benchmarks.md).
    """
    try:
        os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or not our process
        return False
    return True
