"""Configuration of the learner (parsed only in `tat.learner.main`)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tat.bus.options import check_positive, option
from tat.bus.schemas import AGENTS, MAX_MOVES
from tat.bus.session import check_name
from tat.learner.device import ACCELERATORS, SWITCHES, check_settings
from tat.net.architecture import PRESETS, NetworkConfig, preset
from tat.sim.address import parse_address

SCHEDULES = ("thesis", "continuous")
NETWORKS = PRESETS
"""The architectures by name: `tat.net.architecture.PRESETS`, the one table of them."""


def network_config(network: str, agent: str) -> NetworkConfig:
    """The NetworkConfig of a named architecture, with the head the agent needs."""
    if agent not in AGENTS:
        raise ValueError(f"agent {agent!r} not in {AGENTS}")
    return preset(network, "q" if agent == "dqn" else "policy_value")


def check_address(text: str) -> None:
    """ValueError unless `text` is host:port (`tat.sim.address.parse_address`, with a host)."""
    if ":" not in text or not text.rpartition(":")[0]:
        raise ValueError(f"dashboard address {text!r} is not host:port")
    parse_address(text)


@dataclass(frozen=True)
class LearnerConfig:
    """What `tat learner` needs beyond the bus session. Defaults are the thesis's (§8.1, §8.2)."""

    agent: str = option("expire", choices=AGENTS)
    """expi or expire (policy/value network, AlphaZero losses) or dqn (Q network)."""
    schedule: str = option("continuous", choices=SCHEDULES,
                           help="thesis: update after every N episodes (DQN: a step per episode); "
                                "continuous: train on replay samples within --replay-ratio")
    """continuous: train all the time on uniform samples of the replay's window, as fast as
    `replay_ratio` allows; thesis: train after every `episodes_per_update` new episodes
    (Algorithm 4.2) or, for DQN, one training step per new episode (§4.1.3). Continuous is
    the default because the thesis's schedule fits each update to the last 50 games only
    (one pass, ~40 steps), then idles: measured in docs/results.md."""
    network: str = option("default", choices=tuple(sorted(NETWORKS)))
    """The architecture: default = ResNet-20 of §8.1, tiny = for tests."""
    checkpoint_dir: Path | None = option(None, metavar="DIR")
    """Write checkpoints here and resume from the newest (default: none, with a warning)."""
    signing_key: Path | None = option(None, metavar="FILE")
    """The private key (weights.key, `tat.bus.signing`) that signs every weights published
    (default: <checkpoint-dir>/weights.key, made at the first start; without a checkpoint
    directory either, the weights go out unsigned)."""
    log_dir: Path | None = option(None, metavar="DIR")
    """TensorBoard event files (default: none): the learner's scalars by gradient step, and with
    a dashboard its evaluations, self-play returns and search figures by training second in
    DIR/by_training_time (`tat.learner.summary`)."""
    checkpoint_every: float = option(300.0, metavar="SECONDS")
    """Seconds between checkpoints (also one on SIGTERM), 0 = after every published update."""
    episodes_per_update: int = option(50, metavar="N")
    """N of Algorithm 4.2 (§8.2.2): new episodes per update (thesis schedule, EXPI/EXPIRE)."""
    replay_ratio: float = option(8.0, metavar="R")
    """Continuous schedule: most samples trained per position stored (a DQN sample counts
    once per epoch). 1.0 uses each position about once, as the thesis schedule does; at 8 one
    actor's ~10 positions/s keep the learner ~7% busy, on the core the actor leaves free."""
    batch_size: int | None = option(None, metavar="B", none="auto")
    """Positions (or transitions) per gradient step; auto: 32 on a CPU (§8.1), 512 on a GPU.
    `tat.learner.device.BATCH_SIZES` holds them. --publish-every and --weights-average count
    steps, so at 512 a version holds 16 times the samples of one at 32."""
    accelerator: str = option("auto", choices=ACCELERATORS)
    """Where to train: auto = the first GPU TensorFlow sees, else the CPU; gpu = a GPU or stop
    with an error; cpu = the CPU even when a GPU is visible. `tat.learner.device` decides."""
    mixed_precision: str = option("auto", choices=SWITCHES)
    """float16 compute with float32 weights and a scaled loss: auto = on a GPU of compute
    capability 7.0 or more (tensor cores), off on a CPU. The weights published stay float32."""
    xla: str = option("auto", choices=SWITCHES)
    """Compile the training step with XLA: auto = on a GPU, off on a CPU. On this project's
    2-core CPU it was up to 1.3x faster at batch 32 on a busy machine, after a compilation of
    ~20 s at start (deploy/README.md): on is worth measuring, not yet the default."""
    learning_rate: float = option(1e-3, metavar="LR")
    """Adam's learning rate (§8.1), constant."""
    beta_1: float = 0.9
    """Adam's beta_1 (§8.1)."""
    beta_2: float = 0.999
    """Adam's beta_2 (§8.1)."""
    dqn_epochs: int = option(10, metavar="E")
    """DQN: epochs over each training step's sampled batch (§8.2.1)."""
    target_sync: int = option(100, metavar="EPISODES")
    """DQN: copy the candidate into the target network every this many episodes (§8.2.1)."""
    value_mix: float = option(0.0, metavar="BETA")
    """The value target: (1 - BETA) x the return + BETA x the search's root value at that
    position (0: the return alone, as the thesis; "Q+Z" averaging). Positions without a root
    value (DQN, older actors) keep the return."""
    value_bootstrap: int = option(0, metavar="K")
    """The value target of s_t: the rewards of the next K moves plus the newest published
    weights' value of s_{t+K}, where the episode goes on that long (the value half of MuZero
    Reanalyse: old games' targets follow the network as it learns); 0: the return, as the
    thesis. EXPI/EXPIRE on the continuous schedule; --value-mix then mixes the search's root
    value with this target. DQN ignores it (its Q targets bootstrap already), as it ignores
    --value-mix, so that one comparison can set it for every agent."""
    weights_average: float = option(0.995, metavar="DECAY")
    """Decay per gradient step of an exponential moving average of the weights that is
    published instead of the raw weights (0: the raw weights, as the thesis). 0.995 (a time
    constant of 200 steps, two versions) by default: on the 2-core AMD machine it removed the
    single-version collapses of the raw weights in a 2-hour run (docs/results.md)."""
    publish_every: int = option(100, metavar="STEPS")
    """Continuous schedule: gradient steps (DQN: training steps) between weight publications."""
    run: str = "default"
    """Run name: the learner serves tat/<run>/..."""
    id: str = "0"
    """This learner's id in its metrics key tat/<run>/metrics/learner/<id>."""
    poll_interval: float = 0.2
    """Seconds to wait when there is nothing to train on."""
    metrics_interval: float = 5.0
    """Seconds between Metrics publications while idle (one also follows every update)."""
    page: int = 64
    """Episodes asked for per episodes query."""
    sample_chunk: int = 16
    """Continuous schedule: batches drawn per sample query (fewer round trips)."""
    query_timeout: float = 10.0
    """Seconds to wait for the replay's answer."""
    seed: int | None = None
    """Seed of the initial weights and of the shuffles (default: fresh entropy)."""
    dashboard: str | None = option(None, metavar="HOST:PORT", none="off")
    """Where the dashboard's web page and JSON API listen, or off (`tat.dashboard.server`).
    `tat learner` defaults to 127.0.0.1:8080, this machine only; any other address (such as
    0.0.0.0:8080, every interface) must be asked for."""

    def __post_init__(self) -> None:
        if self.dashboard is not None:
            check_address(self.dashboard)
        if self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {', '.join(AGENTS)}, not {self.agent!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, not {self.schedule!r}")
        if self.network not in NETWORKS:
            raise ValueError(f"network must be one of {', '.join(sorted(NETWORKS))}, not {self.network!r}")
        check_name(self.run, "run")
        check_name(self.id, "id")
        check_settings(self.accelerator, self.mixed_precision, self.xla)
        if self.batch_size is not None:
            check_positive(self, ("batch_size",))
        check_positive(self, ("episodes_per_update", "replay_ratio", "learning_rate",
                               "dqn_epochs", "target_sync", "publish_every", "poll_interval",
                               "metrics_interval", "page", "sample_chunk", "query_timeout"))
        if not 0.0 <= self.value_mix <= 1.0:
            raise ValueError(f"value_mix must be in [0, 1], got {self.value_mix}")
        if not 0 <= self.value_bootstrap <= MAX_MOVES:
            raise ValueError(f"value_bootstrap must be in [0, {MAX_MOVES}], got {self.value_bootstrap}")
        if self.value_bootstrap and not self.dqn and self.schedule != "continuous":
            raise ValueError("value_bootstrap needs the continuous schedule")
        if not 0.0 <= self.weights_average < 1.0:
            raise ValueError(f"weights_average must be in [0, 1), got {self.weights_average}")
        if self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        for name in ("beta_1", "beta_2"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")

    @property
    def dqn(self) -> bool:
        return self.agent == "dqn"

    def network_config(self) -> NetworkConfig:
        return network_config(self.network, self.agent)
