"""The architecture of the networks of §8.1 as data: what `tat.network` builds, and the named
presets every component agrees on. No TensorFlow here, so configs and command lines can use
it without loading TensorFlow; `tat.network` builds models from it."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

HEADS = ("policy_value", "q")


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
    value_scale: float = 100.0
    """Seconds per unit of the value/Q outputs: targets are return-to-go / value_scale."""

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, not {self.head!r}")
        if not self.filters or self.blocks_per_stage < 1:
            raise ValueError("need at least one stage of at least one block")
        if self.value_scale <= 0:
            raise ValueError("value_scale must be positive")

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
