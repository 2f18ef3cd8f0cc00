"""TatEnv on the real server: Gymnasium's checker, masks, rejection, termination, truncation."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from tat.sim.env import ENV_ID, TatEnv
from tat.sim.protocol import Action

IDLE_DEATH_BOUND = 300  # steps of 1 s; the idle policy falls in ~100 s


@pytest.fixture
def env(server_binary) -> TatEnv:
    e = TatEnv(dt=1.0)
    yield e
    e.close()


def test_check_env(server_binary) -> None:
    env = gym.make(f"tat.sim.env:{ENV_ID}", render_mode="ansi")
    try:
        check_env(env.unwrapped)
    finally:
        env.close()


def test_reset_info_and_mask(env: TatEnv) -> None:
    obs, info = env.reset(seed=1)
    assert obs.shape == (13, 13, 8) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert obs[6, 11, 0] == 500 and obs[6, 6, 6] == 1 and obs[0, 0, 7] == 30
    assert info["action_mask"].tolist() == [True] * 6 + [False, False, True, False]
    assert info["time"] == 0.0 and info["gold"] == 30.0 and not info["rejected"]
    assert np.array_equal(env.action_masks(), info["action_mask"])


def test_rejected_action(env: TatEnv) -> None:
    obs, _ = env.reset(seed=1)
    after, reward, terminated, truncated, info = env.step(Action.TESLA)  # 30 gold < 50
    assert info["rejected"] and reward == 0.0 and not (terminated or truncated)
    assert np.array_equal(after, obs) and after is not obs
    assert info["time"] == 0.0
    _, reward, _, _, info = env.step(Action.IDLE)
    assert reward == 1.0 and info["time"] == 1.0 and info["gold"] == 33.0


def test_idle_policy_dies(env: TatEnv) -> None:
    env.reset(seed=2)
    total = 0.0
    for step in range(IDLE_DEATH_BOUND):
        obs, reward, terminated, truncated, info = env.step(Action.IDLE)
        total += float(reward)
        if terminated:
            break
    assert terminated and not truncated, f"idle policy still alive after {IDLE_DEATH_BOUND} s"
    assert step <= total <= step + 1  # the last step's reward is the part of a second it stood
    assert info["time"] == pytest.approx(total)
    assert not info["action_mask"].any()  # nothing is valid once the main building fell
    assert obs[:, :, 0].sum() == 0
    _, reward, _, _, info = env.step(Action.IDLE)
    assert info["rejected"] and reward == 0.0


def test_truncated_at_max_time(server_binary) -> None:
    env = TatEnv(dt=1.0, max_time=10)
    try:
        env.reset(seed=3)
        flags = [env.step(Action.IDLE)[2:4] for _ in range(10)]
        assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
        obs, _ = env.reset()  # an unseeded reset reuses the connection
        assert obs[0, 0, 7] == 30
    finally:
        env.close()


def test_seeded_reset_is_reproducible(env: TatEnv) -> None:
    def rollout(seed: int) -> list[bytes]:
        env.reset(seed=seed)
        out = []
        for _ in range(60):
            _, _, terminated, _, _ = env.step(Action.IDLE)
            assert env.last is not None
            out.append(env.last.raw)
            if terminated:
                break
        return out

    assert rollout(11) == rollout(11)


def test_render_ansi(server_binary) -> None:
    env = TatEnv(render_mode="ansi")
    try:
        env.reset(seed=1)
        text = env.render()
        assert text is not None
        assert text.splitlines()[11] == "......M......" and "gold=30" in text
    finally:
        env.close()


def test_exiting_without_close_is_clean(server_binary) -> None:
    """Reset, step, and leave: the interpreter's exit stops the server (it used to abort with
    "Fatal Python error: _enter_buffered_busy", exit 134, three times out of three)."""
    import os
    import subprocess
    import sys
    script = "from tat.sim.env import TatEnv\nenv = TatEnv()\nenv.reset(seed=1)\nenv.step(0)\n"
    for _ in range(3):
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                              env={**os.environ, "TAT_SERVER": str(server_binary)})
        assert done.returncode == 0 and "Fatal" not in done.stderr, done.stderr[-2000:]
