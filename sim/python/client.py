"""A TCP client for one TAT world (one connection = one world, rules §Randomness).

Every input byte gets exactly one reply, in order (terminate excepted), so inputs can be
pipelined: `send()` writes many inputs in one syscall and `recv(n)` reads the n replies.
Searches and actors that evaluate many candidate actions from one saved state
(restore, a, restore, b, ...) spend most of their time in round trips; pipelining turns
n round trips into one. `rollout()` evaluates a state by a whole episode's remainder in
one round trip (the server plays a default policy to the end on a copy of the world), and
`rollouts(n)` pipelines n of them.

The hot path is one `recv_into` a fixed buffer, one `struct.unpack_from` and one
`np.frombuffer` per reply; no per-byte Python.

The wire does not carry the clock, so the client keeps it from the rewards: every accepted
action's reward is the time the main building stood during it — dt, or less on the step that
hits --max-time or in which the main building falls. `time` counts full steps times dt plus
those partial steps (exact, no float drift), across save/restore. Without the server's dt
it is still right, only summed in float.
"""
from __future__ import annotations

import socket
import struct
import time as _time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from types import TracebackType

from tat.sim.launcher import ServerConfig, TatServer
from tat.sim.protocol import (
    CONTROL_SHIFT,
    INPUT_RESET,
    INPUT_RESTORE,
    INPUT_SAVE,
    INPUT_TERMINATE,
    MAX_MESSAGE_LEN,
    N_ACTIONS,
    Control,
    Header,
    Observation,
    ProtocolError,
    RolloutPolicy,
    decode_first_output,
    decode_observation,
    first_output_length,
    input_openings,
    message_length,
    rollout_input,
    seed_input,
    split_inputs,
)

BUFFER_SIZE = 1 << 16
MAX_PENDING = 4096
"""Most unanswered inputs allowed: our input bytes (up to 9 an input, for seeds: 36 KiB) must
fit the socket buffers, or the server blocks writing replies we are not reading while we
block writing inputs it is not reading."""
PIPELINE_CHUNK = 1024
_TERMINATE_BYTES = bytes(range(INPUT_TERMINATE, INPUT_TERMINATE + 32))


class ConnectionClosedError(ConnectionError):
    """The server closed the connection while replies were still owed."""


class ServerFullError(ConnectionClosedError):
    """The server closed a new connection before its first output: it serves as many
    clients as its --max-connections allows (its log says "refused a connection")."""


class RolloutRejectedError(RuntimeError):
    """The server rejected a ROLLOUT of a known policy (it could not copy the world)."""


class TatClient:
    """One connection to a tat-server, optionally owning the server process.

    `TatClient(port=p)` connects to an existing server; `TatClient()` starts a private
    server (with `dt`, `seed`, `max_time`) and stops it on `close()`.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int | None = None,
        *,
        dt: float | None = None,
        seed: int | None = None,
        max_time: float | None = None,
        timeout: float = 10.0,
        binary: str | None = None,
    ) -> None:
        self.server: TatServer | None = None
        if port is None:
            self.server = TatServer(ServerConfig(dt=dt, seed=seed, max_time=max_time, host=host, once=True),
                                    binary=binary)
            self.server.start()
            host, port = self.server.address
        elif seed is not None or max_time is not None:
            raise ValueError("seed/max_time are server options; they need a server this client starts")
        self.address = (host, port)
        self.dt = 1.0 if dt is None else float(dt)
        self.timeout = timeout
        self._buf = bytearray(BUFFER_SIZE)
        self._view = memoryview(self._buf)
        self._r = 0
        self._w = 0
        self._pending: deque[int] = deque()
        self._dt32 = struct.unpack(">f", struct.pack(">f", self.dt))[0]  # dt as the wire sends it
        self._clock = (0, 0.0)  # (full steps, seconds of partial steps) since reset
        self._saved_clock: tuple[int, float] | None = None
        self.last: Observation | None = None
        """The most recent reply."""
        try:
            try:
                self._sock: socket.socket | None = socket.create_connection(self.address, timeout=timeout)
            except OSError as exc:
                raise ConnectionError(f"cannot connect to {self._where()}: {exc.strerror or exc}") from exc
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.header: Header = self._read_header()
        except BaseException:
            self.close()
            raise

    # --- one input, one reply ----------------------------------------------------

    def step(self, action: int) -> Observation:
        """Take action 0-9; rejected actions come back with `rejected` set and the state unchanged."""
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action id must be 0-{N_ACTIONS - 1}, got {action}")
        return self._one(int(action))

    def reset(self) -> Observation:
        """Back to the initial state; the PRNG keeps running, so episodes differ."""
        return self._one(INPUT_RESET)

    def save(self) -> Observation:
        """Copy the world (not the PRNG) into this connection's one save slot."""
        return self._one(INPUT_SAVE)

    def restore(self) -> Observation:
        """Copy the saved world back (rejected if nothing was saved); futures are resampled."""
        return self._one(INPUT_RESTORE)

    def seed(self, seed: int) -> Observation:
        """Replace this connection's PRNG by the stream of `seed` (an unsigned 64-bit
        integer); the world is unchanged. With a seed before every move an episode replays
        byte for byte from its seeds and moves (docs/protocol.md "Seed")."""
        self.send(seed_input(seed))
        return self.recv(1)[0]

    def rollout(self, policy: int = RolloutPolicy.IDLE) -> float:
        """The return of one rollout from the current state: the server plays `policy`
        (0 idle, 1 uniformly random valid) to the episode's end on a copy of the world and
        replies with the unchanged state (`last`, its `rollout` flag set). The world, the
        save slot and the clock stay; the PRNG runs on, so repeated rollouts differ. 0 once
        the episode is over."""
        return self._rollout_return(self._one(rollout_input(policy)))

    def rollouts(self, n: int, policy: int = RolloutPolicy.IDLE) -> list[float]:
        """The returns of n rollouts from the current state, pipelined (one round trip)."""
        byte = rollout_input(policy)
        return [self._rollout_return(o) for o in self.pipeline(bytes((byte,)) * n)]

    @staticmethod
    def _rollout_return(obs: Observation) -> float:
        if obs.rejected or not obs.rollout:
            raise RolloutRejectedError("tat-server rejected a rollout (out of memory?)")
        return obs.reward

    def _one(self, byte: int) -> Observation:
        self.send((byte,))
        return self.recv(1)[0]

    # --- pipelining ----------------------------------------------------------------

    def send(self, inputs: Sequence[int] | bytes) -> None:
        """Write input bytes in one syscall without waiting; read the replies with `recv`.

        Each item is one input byte: action ids 0-9 are their own byte, controls are
        INPUT_RESET/INPUT_SAVE/INPUT_RESTORE and `rollout_input(policy)` (its reply is the
        unchanged state with `rollout` set and the return as `reward`), but for a seed,
        whose nine bytes (`seed_input`) are one input. Unknown bytes are sent as they are
        (the server answers them as rejected); terminate is refused here because it gets
        no reply — use `close()`.
        """
        data = bytes(inputs)
        openings = input_openings(data)
        if len(openings.translate(None, _TERMINATE_BYTES)) != len(openings):
            raise ValueError("terminate has no reply and cannot be pipelined; call close()")
        if len(self._pending) + len(openings) > MAX_PENDING:
            raise ValueError(f"more than {MAX_PENDING} unanswered inputs; recv() some first")
        sock = self._socket()
        try:
            sock.sendall(data)
        except OSError as exc:
            self._broken()
            raise ConnectionClosedError(f"sending to {self._where()} failed: {exc}") from exc
        self._pending.extend(openings)

    def recv(self, n: int) -> list[Observation]:
        """Read the next n replies, in the order their inputs were sent."""
        if n > len(self._pending):
            raise ValueError(f"asked for {n} replies but only {len(self._pending)} inputs are unanswered")
        out: list[Observation] = []
        while len(out) < n:
            try:
                length = message_length(self._view[: self._w], self._r)
                obs = None
                if length is not None and self._w - self._r >= length:
                    obs = decode_observation(self._view[self._r : self._r + length])
            except ProtocolError:
                self._broken()
                raise
            if obs is not None:
                self._r += len(obs.raw)
                self._account(self._pending.popleft(), obs)
                out.append(obs)
            else:
                self._fill(f"reply {len(out) + 1} of {n}")
        return out

    def pipeline(self, inputs: Sequence[int] | bytes) -> list[Observation]:
        """send + recv for any number of inputs, chunked so the socket buffers never jam."""
        data = bytes(inputs)
        out: list[Observation] = []
        for chunk in _chunks(data):
            self.send(chunk)
            out += self.recv(len(input_openings(chunk)))
        return out

    @property
    def pending(self) -> int:
        """Inputs sent whose replies have not been read."""
        return len(self._pending)

    @property
    def time(self) -> float:
        """Simulated seconds the main building has stood since reset (the sum of rewards)."""
        steps, partial = self._clock
        return steps * self.dt + partial

    # --- buffer and bookkeeping ------------------------------------------------------

    def _account(self, byte: int, obs: Observation) -> None:
        """Track the clock and save slot from each (input, reply) pair."""
        self.last = obs
        if obs.rejected:
            return
        if byte < N_ACTIONS:
            steps, partial = self._clock
            self._clock = (steps + 1, partial) if obs.reward == self._dt32 else (steps, partial + obs.reward)
            return
        # The server ignores the low bits of reset/save/restore; a rollout changes
        # neither the world nor the clock.
        control = byte >> CONTROL_SHIFT
        if control == Control.RESET:
            self._clock = (0, 0.0)
        elif control == Control.SAVE:
            self._saved_clock = self._clock
        elif control == Control.RESTORE and self._saved_clock is not None:
            self._clock = self._saved_clock

    def _fill(self, what: str) -> None:
        """recv_into the buffer once, compacting first so a whole message always fits."""
        if self._r == self._w:
            self._r = self._w = 0
        elif BUFFER_SIZE - self._w < MAX_MESSAGE_LEN:
            rest = bytes(self._view[self._r : self._w])
            self._view[: len(rest)] = rest
            self._r, self._w = 0, len(rest)
        sock = self._socket()
        try:
            got = sock.recv_into(self._view[self._w :])
        except TimeoutError:
            raise TimeoutError(
                f"no data from {self._where()} for {self.timeout} s while waiting for {what} "
                f"({self._w - self._r} bytes buffered, {len(self._pending)} replies owed)"
            ) from None
        except OSError as exc:
            self._broken()
            raise ConnectionClosedError(f"receiving from {self._where()} failed: {exc}") from exc
        if got == 0:
            buffered = self._w - self._r
            self._broken()
            raise ConnectionClosedError(
                f"{self._where()} closed the connection while waiting for {what} "
                f"({buffered} bytes of a partial message buffered, {len(self._pending)} replies owed)"
            )
        self._w += got

    def _read_header(self) -> Header:
        """Read the first output: 3 bytes tell how many health floats follow."""
        while self._w < 3:
            try:
                self._fill("the first output")
            except ConnectionClosedError as exc:
                if self._w == 0:  # closed before a byte: how tat-server refuses one over its cap
                    raise ServerFullError(
                        f"{self._where()} refused the connection (closed it before its first output): it is "
                        "serving as many clients as its --max-connections allows; wait for one to close, "
                        "or start it with a larger --max-connections") from exc
                raise
        want = first_output_length(self._buf[2])  # at most 3 + 4 * 255, fits the buffer
        while self._w < want:
            self._fill("the first output")
        header = decode_first_output(self._view[:want])
        self._r = want
        return header

    def _socket(self) -> socket.socket:
        if self._sock is None:
            raise ConnectionClosedError(f"connection to {self._where()} is closed")
        return self._sock

    def _where(self) -> str:
        return f"tat-server {self.address[0]}:{self.address[1]}"

    def _broken(self) -> None:
        """The stream cannot be trusted after a failed read/write: drop the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # --- teardown --------------------------------------------------------------------

    def close(self, timeout: float = 2.0) -> None:
        """Send terminate, wait (bounded) for the server to close, stop an owned server."""
        sock, self._sock = getattr(self, "_sock", None), None
        if sock is not None:
            try:
                sock.sendall(bytes((INPUT_TERMINATE,)))
                sock.shutdown(socket.SHUT_WR)
                deadline = _time.monotonic() + timeout
                while (left := deadline - _time.monotonic()) > 0:
                    sock.settimeout(left)
                    if not sock.recv(BUFFER_SIZE):
                        break
            except OSError:
                pass
            finally:
                sock.close()
        self._pending.clear()
        if self.server is not None:
            self.server.stop()

    @property
    def closed(self) -> bool:
        """True once the connection is gone (closed by us or lost)."""
        return self._sock is None

    def __enter__(self) -> TatClient:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_sock", None) is not None or getattr(self, "server", None) is not None:
            try:
                self.close(timeout=0.2)
            except Exception:  # noqa: BLE001 - never raise from a finaliser
                pass


def _chunks(data: bytes) -> Iterator[bytes]:
    """`data` in pieces of about PIPELINE_CHUNK bytes, none cutting a seed input in two."""
    if len(input_openings(data)) == len(data):
        yield from (data[i : i + PIPELINE_CHUNK] for i in range(0, len(data), PIPELINE_CHUNK))
        return
    piece = bytearray()
    for one in split_inputs(data):
        piece += one
        if len(piece) >= PIPELINE_CHUNK:
            yield bytes(piece)
            piece.clear()
    if piece:
        yield bytes(piece)


def step_all(clients: Sequence[TatClient], inputs: Iterable[int | bytes]) -> list[Observation]:
    """One input (or call: inputs as bytes, a seed and a move say) to each of K clients,
    every one written before any reply is read (so the server steps the other worlds while
    the first reply is awaited), and the K replies to the last input of each: one lockstep
    round of K games (`tat eval`'s greedy episodes, DQN self-play)."""
    sent = []
    for client, value in zip(clients, inputs, strict=True):
        call = value if isinstance(value, bytes) else bytes((int(value),))
        client.send(call)
        sent.append(len(input_openings(call)))
    return [client.recv(n)[-1] for client, n in zip(clients, sent)]
