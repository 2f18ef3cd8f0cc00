"""Configuration of the replay service (parsed only in `tat.replay.main`)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tat.bus.options import option
from tat.bus.schemas import MAX_ACK_IDS
from tat.bus.wire import MAX_PAYLOAD, NAME


@dataclass(frozen=True)
class ReplayConfig:
    """What `tat replay` needs beyond the bus session."""

    store: Path = option(metavar="DIR")
    """Directory of the SQLite store (created if missing); survives restarts."""
    run: str = "default"
    """Run name: the service serves tat/<run>/..."""
    id: str = "0"
    """This replay's id in its acks and its metrics key tat/<run>/metrics/replay/<id>."""
    window: int = option(100_000, metavar="N")
    """Sample positions from the most recent N moves over all stored episodes."""
    transitions: int = option(5000, metavar="N")
    """DQN transition buffer: the most recent N moves (thesis §8.2.1)."""
    max_payload: int = option(MAX_PAYLOAD, metavar="BYTES")
    """Bigger episode payloads are rejected unread ("oversized"); also bounds replies."""
    metrics_interval: float = option(5.0, metavar="SECONDS")
    """Seconds between Metrics publications."""
    batch: int = 64
    """Most episodes stored in one transaction (one fsync) before they are acknowledged."""
    inbox: int = 256
    """Messages buffered between zenoh's threads and the service loop; when full, zenoh's
    receive thread waits, and BLOCK congestion control slows the publishers down."""
    seed: int | None = None
    """Seed of the sampling RNG (default: fresh entropy)."""

    def __post_init__(self) -> None:
        for name in ("run", "id"):
            if not NAME.fullmatch(getattr(self, name)):
                raise ValueError(f"{name} {getattr(self, name)!r} must match {NAME.pattern}")
        for name in ("window", "transitions", "max_payload", "batch", "inbox"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.batch > MAX_ACK_IDS:
            raise ValueError(f"batch must be <= {MAX_ACK_IDS} (the ids of one Ack), got {self.batch}")
        if self.metrics_interval <= 0:
            raise ValueError(f"metrics_interval must be > 0, got {self.metrics_interval}")
