"""Configuration of the evaluator (parsed only in `tat.evaluator.main`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tat.bus.options import check_positive, option
from tat.bus.runfiles import RunFiles
from tat.bus.session import check_name
from tat.net.architecture import PRESETS as NETWORKS


@dataclass(frozen=True)
class EvalConfig:
    """What `tat eval` needs beyond the bus session (thesis §8.3)."""

    store: Path = RunFiles().eval_store
    """Directory of the results' SQLite file and the kept weights: the run's <dir>/eval, as `tat
    run` lays a run out (`tat.bus.runfiles`; `tat eval` derives it from --run and --dir)."""
    run: str = "default"
    """Run name: weights come from tat/<run>/weights, results go to tat/<run>/eval/<version>."""
    id: str = "0"
    """This evaluator's id in its metrics key tat/<run>/metrics/eval/<id>."""
    episodes: int = option(50, metavar="N")
    """Episodes per evaluated version, played in lockstep (§8.3: 50)."""
    every: int = option(1, metavar="K")
    """Evaluate versions that are multiples of K (1: every version)."""
    dt: float | None = None
    """The tat-server's --dt, which must match the actors' for comparable returns (default:
    the server's)."""
    max_time: float | None = option(None, metavar="SECONDS")
    """The tat-server's --max-time episode cut (default: the server's)."""
    seed: int | None = None
    """The tat-server's --seed (default: fresh entropy)."""
    poll_interval: float = 0.5
    """Seconds between looks for newer weights while idle."""
    wait_log_interval: float = 30.0
    """Seconds between "waiting for weights" log lines."""
    query_timeout: float = 10.0
    """Seconds to wait for the learner's weights/latest answer."""
    heartbeat_s: float = option(10.0, flag="--heartbeat", metavar="SECONDS")
    """Seconds between Metrics while no evaluation finishes (weights refused or invalid,
    what the process costs), so a silent or refusing evaluator shows on the dashboard."""
    keep_every: int = option(10, metavar="K")
    """Keep the weights of every K-th version in <store>/weights/, beside the best one (`tat
    export` turns them into models). The best evaluated version is always kept there too:
    `tat.evaluator.kept`."""
    networks: tuple[str, ...] = field(default=tuple(NETWORKS))
    """Architectures the evaluator recognises by fingerprint."""
    weights_key: Path | None = option(None, metavar="FILE")
    """The learner's public key (weights.pub, `tat.bus.signing`): weights it did not sign are
    refused (default: none, every weights taken unverified, with a warning at start)."""

    def __post_init__(self) -> None:
        check_name(self.run, "run")
        check_name(self.id, "id")
        check_positive(self, ("episodes", "every", "keep_every", "poll_interval", "wait_log_interval",
                               "query_timeout", "heartbeat_s"))
        for name in ("dt", "max_time"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        unknown = set(self.networks) - set(NETWORKS)
        if unknown:
            raise ValueError(f"unknown networks {sorted(unknown)}; known: {sorted(NETWORKS)}")
