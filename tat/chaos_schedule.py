"""What a `tat chaos` run is set to (`ChaosConfig`) and its seeded schedule of faults: every
kind of fault, the child each hits, how long a freeze holds, and when each comes (`schedule`)."""
from __future__ import annotations

import random
from dataclasses import dataclass, field

KINDS = ("kill-actor", "kill-server", "kill-replay", "kill-learner", "kill-evaluator", "kill-router", "stall-learner",
         "stall-replay", "cut-router")
"""Every fault the schedule draws from; each appears at least once when there are enough faults."""

TARGETS = {"kill-replay": "replay", "stall-replay": "replay", "kill-evaluator": "eval", "kill-router": "router",
           "cut-router": "router"}
"""The child a fault hits, by kind (the actors' are drawn; the learner's is the rest)."""


def freeze_s(config: ChaosConfig, kind: str) -> float | None:
    """How long a freeze (SIGSTOP, then SIGCONT) holds its target; None for a kill."""
    return {"stall-learner": config.stall_s, "cut-router": config.cut_s,
            "stall-replay": config.replay_stall_s}.get(kind)


@dataclass(frozen=True)
class ChaosConfig:
    seed: int = 1
    """Seeds the schedule (which faults, when, on which actor) and the system."""
    faults: int = 14
    duration_s: float = 600.0
    """Seconds over which the faults are spread, after the warm-up."""
    min_gap_s: float = 20.0
    """At least this long between two faults."""
    stall_s: float = 20.0
    """How long the learner stays frozen (stall-learner)."""
    cut_s: float = 30.0
    """How long the router stays frozen (cut-router)."""
    replay_stall_s: float = 8.0
    """How long the replay stays frozen (stall-replay): less than the sessions' 10 s lease, so
    its session lives on and what was sent to it waits, and more than the run's resend time
    (`tat.chaos_cli.CHAOS_RUN.resend_after`), so the actors send again what it has not
    acknowledged: copies it must drop."""
    settle_s: float = 60.0
    """Quiet time after the last fault before the books are closed."""
    recovery_timeout_s: float = 180.0
    """A fault not recovered from within this long fails the run."""
    warmup_timeout_s: float = 180.0
    rogue_bursts: int = 20
    """Bursts of hostile messages a rogue peer with an actor's password sends at seeded random
    moments over the duration (`tat.rogue.RoguePeer`); 0: no rogue."""

    def __post_init__(self) -> None:
        if self.faults < 1:
            raise ValueError(f"--faults must be at least 1, not {self.faults}")
        if self.min_gap_s <= 0 or self.duration_s < self.min_gap_s * (self.faults - 1):
            raise ValueError(f"--duration {self.duration_s:g} s cannot hold {self.faults} faults "
                             f"{self.min_gap_s:g} s apart")
        if self.rogue_bursts < 0:
            raise ValueError(f"--rogue must be >= 0, not {self.rogue_bursts}")
        for name in ("stall_s", "cut_s", "replay_stall_s", "settle_s", "recovery_timeout_s", "warmup_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.removesuffix('_s').replace('_', '-')} must be > 0")


@dataclass
class Fault:
    at_s: float
    """Seconds after the warm-up."""
    kind: str
    target: str
    """The child it hits (actor-0, replay, …)."""
    injected_s: float | None = None
    resumed_s: float | None = None
    """For a freeze: when it was let go (recovery counts from here)."""
    recovered_s: float | None = None
    resendable: int | None = None
    """stall-replay: episodes the actors finished while the replay was frozen early enough to
    be sent again before it was let go (so copies must follow)."""
    copies: int | None = None
    """stall-replay: copies the replay dropped from its freeze until the next fault (or the books)."""
    note: str = ""
    baseline: dict = field(default_factory=dict)

    @property
    def injected(self) -> float:
        """When it was injected (asked only of injected faults)."""
        assert self.injected_s is not None, f"{self.kind} {self.target} was not injected"
        return self.injected_s

    @property
    def recovery_s(self) -> float | None:
        start = self.resumed_s if self.resumed_s is not None else self.injected_s
        return None if self.recovered_s is None or start is None else self.recovered_s - start


def schedule(config: ChaosConfig, actors: list[str]) -> list[Fault]:
    """The seeded faults: every kind once (as far as `faults` allows), the rest drawn at random,
    in random order, at random moments at least `min_gap_s` apart."""
    rng = random.Random(config.seed)
    if config.faults <= len(KINDS):
        kinds = rng.sample(KINDS, config.faults)
    else:
        kinds = list(KINDS) + [rng.choice(KINDS) for _ in range(config.faults - len(KINDS))]
    rng.shuffle(kinds)
    spare = config.duration_s - config.min_gap_s * (config.faults - 1)
    offsets = sorted(rng.uniform(0, spare) for _ in range(config.faults))
    faults = []
    for i, (kind, offset) in enumerate(zip(kinds, offsets)):
        target = TARGETS.get(kind, "learner")
        if kind in ("kill-actor", "kill-server"):
            target = rng.choice(actors)
        faults.append(Fault(round(offset + i * config.min_gap_s, 1), kind, target))
    return faults
