"""The architecture of the networks of §8.1 as data: what `tat.net.network` builds, and the named
presets every component agrees on. No TensorFlow here, so configs and command lines can use
it without loading TensorFlow; `tat.net.network` builds models from it."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

HEADS = ("policy_value", "q")
ENGINES = ("tf", "tflite")
"""Inference engines (`tat.net.lite`): TensorFlow's compiled graphs, or TensorFlow Lite with XNNPACK."""

TAT_INPUT_DIVISORS: tuple[float, ...] = (500.0, 100.0, 500.0, 100.0, 500.0, 32.0, 1.0, 50.0)
"""What the network divides each channel of the thesis's [13, 13, 8] tensor by (§8.1 keeps raw
health up to 500 and raw gold): building health by its type's maximum (main, house, turret,
tesla, wall = 500, 100, 500, 100, 500), the infected count by 32 (the spawner's wave at 30 s,
so a field's count stays near [0, 1] in the part of a game the agent lives through; the wire
clips at 127), the target marker as it is, gold by 50 (the dearest building, the tesla).
Unscaled, health and gold dwarf every other input and the first batch norm's statistics
swing with the policy's gold hoarding, which inference mode then gets wrong."""


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of the network; every field enters the weights' fingerprint."""

    board: int = 13
    """Edge of the square input map, in fields (§8.1: 13)."""
    planes: int = 8
    """Channels per field of the input tensor (§8.1: 8)."""
    actions: int = 10
    """Size of the action space |A| (Table 6.2: 10)."""
    filters: tuple[int, ...] = (16, 32, 64)
    """Filters of each stage; stages after the first start with a stride-2 block."""
    blocks_per_stage: int = 3
    """Basic blocks (two 3x3 convs each) per stage; 3 gives ResNet-20."""
    head: Literal["policy_value", "q"] = "policy_value"
    """'policy_value' for EXPI/EXPIRE, 'q' for DQN."""
    value_scale: float = 10.0
    """Seconds per unit of the value/Q outputs: targets are return-to-go / value_scale. 10 s
    gives the value MSE the size of the policy cross-entropy (returns-to-go spread by ~8 s,
    so a constant predictor's MSE is ~0.6, against a cross-entropy of ~1-2 nats); at 100 s
    the value term was ~0.3% of the loss and the value head hardly learnt."""
    input_divisors: tuple[float, ...] = TAT_INPUT_DIVISORS
    """Per-channel divisors applied by the network's first layer (one per plane)."""
    batch_norm_momentum: float = 0.9
    """Momentum of the batch norms' moving statistics, which inference (actors, evaluator)
    uses. Keras's 0.99 averages over ~100 steps, more than one publication apart, so the
    published statistics lag the weights; 0.9 forgets in ~10 steps."""
    initial_value: float = 13.0
    """Seconds the untrained value head predicts for every state (about the mean return-to-go
    of the idle and random policies, whose episodes last ~26 s). The policy head starts
    uniform: version 0's search is steered by rewards and terminals, not by noise."""

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, not {self.head!r}")
        if not self.filters or self.blocks_per_stage < 1:
            raise ValueError("need at least one stage of at least one block")
        if self.value_scale <= 0:
            raise ValueError("value_scale must be positive")
        if len(self.input_divisors) != self.planes or min(self.input_divisors) <= 0:
            raise ValueError(f"input_divisors must be {self.planes} positive numbers, not {self.input_divisors}")
        if not 0.0 <= self.batch_norm_momentum < 1.0:
            raise ValueError("batch_norm_momentum must be in [0, 1)")

    @property
    def depth(self) -> int:
        """Weighted layers: stem + two convs per block + the dense head."""
        return 2 + 2 * self.blocks_per_stage * len(self.filters)

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return (self.board, self.board, self.planes)


PRESETS: dict[str, NetworkConfig] = {
    "default": NetworkConfig(),  # ResNet-20 of §8.1: 274,827 parameters with the policy/value head
    "tiny": NetworkConfig(filters=(4, 8, 8), blocks_per_stage=1),  # for tests and smoke runs
}
"""The architectures by name (--network); receivers find them by the weights' fingerprint."""


def preset(name: str, head: str = "policy_value") -> NetworkConfig:
    """The named architecture with the given head ("policy_value" or "q")."""
    if name not in PRESETS:
        raise ValueError(f"network {name!r} is not one of {sorted(PRESETS)}")
    if head not in HEADS:
        raise ValueError(f"head {head!r} is not one of {HEADS}")
    return replace(PRESETS[name], head=head)  # type: ignore[arg-type]
