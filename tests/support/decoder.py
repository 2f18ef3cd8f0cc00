"""A stream decoder of regular outputs over `tat.sim.protocol`, for the protocol tests."""
from __future__ import annotations

from collections.abc import Iterator

from tat.sim.protocol import Observation, decode_observation, message_length


class Decoder:
    """Incremental decoder over a byte stream of regular outputs (for pipelined replies).

    `feed` appends bytes; `next()` returns the next complete `Observation` or None, as the
    client's socket loop does with its own buffer: the tests check the framing with it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Append received bytes."""
        if self._pos and self._pos >= len(self._buf) // 2:
            del self._buf[: self._pos]
            self._pos = 0
        self._buf += data

    @property
    def buffered(self) -> int:
        """Bytes received but not yet decoded."""
        return len(self._buf) - self._pos

    def next(self) -> Observation | None:
        """Decode the next complete message, or None if it has not fully arrived."""
        n = message_length(self._buf, self._pos)
        if n is None or self.buffered < n:
            return None
        obs = decode_observation(memoryview(self._buf)[self._pos : self._pos + n])
        self._pos += n
        return obs

    def __iter__(self) -> Iterator[Observation]:
        """Yield every complete message currently buffered."""
        while (obs := self.next()) is not None:
            yield obs
