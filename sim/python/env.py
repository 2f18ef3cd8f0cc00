"""A Gymnasium environment over a tat-server connection.

    import gymnasium as gym
    env = gym.make("tat.sim.env:tat/TAT-v0", dt=1.0)   # the module prefix registers it

Observations are the [13, 13, 8] float32 tensor of thesis §8.1 (`observation.to_tensor`);
actions are Discrete(10) with the ids of Table 6.2; the reward is the seconds the main
building stood during the step, so an episode's return is its survival time.

`info` of reset and step: `action_mask` bool[10] (index = action id), `time` (simulated seconds
the main building has stood since reset — the world clock while it stands, the survival time
once it fell), `gold`, and `rejected`.

Design decisions:
- `reset(seed=s)` starts a fresh private server with `--seed s`, which makes seeded episodes
  reproducible whatever the server does with its PRNG across connections. `reset()` without a
  seed sends the reset control on the open connection: the PRNG keeps running and the next
  episode differs, which is what training wants. The very first unseeded reset seeds the
  server from `self.np_random`, so `env.reset(seed=...)` followed by unseeded resets is a
  reproducible sequence too.
- An action invalid in the current state (`info["action_mask"]` false) is not an error: the
  server rejects it and the world does not change. `step` then returns the same observation,
  reward 0, terminated/truncated as before, and `info["rejected"] = True`. Agents that want
  the penalty of a wasted step can add it from that flag.
- With `address="host:port"` the env uses an existing server; seeds cannot be applied there
  (it has its own `--seed`), so a seeded reset only opens a new connection (a new world).
"""
from __future__ import annotations

import sys
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tat.sim.address import parse_address
from tat.sim.board import render_board
from tat.sim.client import TatClient
from tat.sim.observation import CH_GOLD, CH_INFECTED, CH_TARGET, SHAPE, to_tensor
from tat.sim.protocol import MAX_HEALTH, MAX_INFECTED, N_ACTIONS, N_BUILDING_TYPES, Observation

ENV_ID = "tat/TAT-v0"
GOLD_HIGH = float(np.finfo(np.float32).max)
"""Gold has no upper limit (income grows with houses and --max-time), so channel 7 is bounded
only by float32 itself; a finite bound keeps check_env's "infinite Box" warning away."""


def observation_space(max_health: tuple[float, ...] = MAX_HEALTH) -> spaces.Box:
    """Per-channel bounds: building health <= max_hp, infected <= 127, target in {0, 1}."""
    high = np.zeros(SHAPE, dtype=np.float32)
    high[:, :, :N_BUILDING_TYPES] = np.asarray(max_health, dtype=np.float32)
    high[:, :, CH_INFECTED] = MAX_INFECTED
    high[:, :, CH_TARGET] = 1.0
    high[:, :, CH_GOLD] = GOLD_HIGH
    return spaces.Box(low=np.zeros(SHAPE, dtype=np.float32), high=high, dtype=np.float32)


class TatEnv(gym.Env[np.ndarray, np.int64]):
    """TAT as a Gymnasium env; see the module docstring for reset and rejection semantics."""

    metadata = {"render_modes": ["ansi", "human"], "render_fps": 4}

    def __init__(
        self,
        dt: float = 1.0,
        max_time: float | None = None,
        address: str | None = None,
        render_mode: str | None = None,
        timeout: float = 10.0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.dt = float(dt)
        self.max_time = max_time
        self.address = parse_address(address) if address else None
        self.render_mode = render_mode
        self.timeout = timeout
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.client: TatClient | None = None
        self.last: Observation | None = None
        """The last decoded reply (raw bytes, mask, flags) for callers that need more than the tensor."""
        self._tensor: np.ndarray | None = None

    # --- Gymnasium API ----------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; a seed means a fresh server with that --seed (reproducible)."""
        super().reset(seed=seed)
        if seed is not None or self.client is None or self.client.closed:
            server_seed = seed if seed is not None else int(self.np_random.integers(2**63))
            self._reconnect(server_seed)
        assert self.client is not None
        obs = self.client.reset()
        return self._accept(obs), self._info(obs)

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance dt seconds; an invalid action leaves the state as it was (info["rejected"])."""
        if self.client is None or self._tensor is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        obs = self.client.step(int(action))
        if obs.rejected:
            assert self.last is not None
            prev = self.last
            self.last = obs
            return self._tensor.copy(), 0.0, prev.terminal, prev.truncated, self._info(obs)
        return self._accept(obs), float(obs.reward), obs.terminal, obs.truncated, self._info(obs)

    def render(self) -> str | None:
        """"ansi": the ASCII board and a status line; "human": the same, printed."""
        if self.render_mode is None or self.last is None:
            return None
        text = render_board(self.last) + self._status() + "\n"
        if self.render_mode == "human":
            sys.stdout.write(text)
            return None
        return text

    def close(self) -> None:
        """Terminate the connection and stop a private server; safe to call twice."""
        if self.client is not None:
            self.client.close()
            self.client = None

    # --- helpers ----------------------------------------------------------------------

    def action_masks(self) -> np.ndarray:
        """bool[10] valid actions of the current state (the name sb3-contrib looks for)."""
        if self.last is None:
            raise RuntimeError("call reset() first")
        return self.last.valid.copy()

    def _reconnect(self, seed: int) -> None:
        self.close()
        if self.address is None:
            self.client = TatClient(dt=self.dt, seed=seed, max_time=self.max_time, timeout=self.timeout)
        else:
            self.client = TatClient(*self.address, dt=self.dt, timeout=self.timeout)

    def _accept(self, obs: Observation) -> np.ndarray:
        self.last = obs
        self._tensor = to_tensor(obs, self.client.header.max_health if self.client else MAX_HEALTH)
        return self._tensor.copy()

    def _info(self, obs: Observation) -> dict[str, Any]:
        assert self.client is not None
        return {
            "action_mask": obs.valid.copy(),
            "time": self.client.time,
            "gold": float(obs.gold),
            "rejected": bool(obs.rejected),
        }

    def _status(self) -> str:
        assert self.last is not None and self.client is not None
        o = self.last
        return f"t={self.client.time:g}s gold={o.gold:.1f} target={o.target} valid={o.valid_actions}"


def register() -> None:
    """Register ENV_ID with Gymnasium (idempotent); importing this module does it."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="tat.sim.env:TatEnv")


register()
