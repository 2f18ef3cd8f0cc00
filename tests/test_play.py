"""`tat play` driven through tmux: real keys in, the real screen out, the real server behind."""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # `make test-fast` leaves it out

ROW = re.compile(r"^\s*(\d{1,2})  ([.MHTEW1-9+]{13})")
STATUS = re.compile(r"time\s+([\d.]+) s\s+gold\s+([\d.]+)")
TARGET = re.compile(r"target \[(\d+), (\d+)\]")
POLL_LIMIT = 10.0


class Pane:
    """One tmux session on a private tmux server socket, stopped at the end of the test."""

    def __init__(self, socket: str, command: list[str], env: dict[str, str], log: Path) -> None:
        self.socket = socket
        self.log = log
        self.tmux = shutil.which("tmux") or "tmux"
        cmd = " ".join(shlex.quote(c) for c in command) + " 2>" + shlex.quote(str(log))
        self._run("-f", "/dev/null", "new-session", "-d", "-s", "play", "-x", "120", "-y", "40", cmd, env=env)

    def _run(self, *args: str, env: dict[str, str] | None = None) -> str:
        proc = subprocess.run([self.tmux, "-L", self.socket, *args], capture_output=True, text=True, timeout=10,
                              env=env)
        if proc.returncode != 0:
            raise RuntimeError(f"tmux {' '.join(args)}: {proc.stderr.strip()}")
        return proc.stdout

    def keys(self, *keys: str) -> None:
        self._run("send-keys", "-t", "play", *keys)

    def text(self) -> str:
        return self._run("capture-pane", "-p", "-t", "play")

    def alive(self) -> bool:
        return subprocess.run([self.tmux, "-L", self.socket, "has-session", "-t", "play"], capture_output=True,
                              timeout=10).returncode == 0

    def wait_for(self, check: Callable[[str], bool], what: str, limit: float = POLL_LIMIT) -> str:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            screen = self.text()
            if check(screen):
                return screen
            time.sleep(0.05)
        screen = self.text() if self.alive() else "(session gone)"
        errors = self.log.read_text() if self.log.exists() else ""
        raise AssertionError(f"{what} not seen within {limit} s; screen:\n{screen}\nstderr:\n{errors}")

    def stop(self) -> None:
        subprocess.run([self.tmux, "-L", self.socket, "kill-server"], capture_output=True, timeout=10)


def board(screen: str) -> dict[int, str]:
    return {int(m[1]): m[2] for line in screen.splitlines() if (m := ROW.match(line))}


def status(screen: str) -> tuple[float, float] | None:
    """(time, gold) from the status line, None until it is drawn."""
    m = STATUS.search(screen)
    return (float(m[1]), float(m[2])) if m else None


@pytest.fixture
def pane_factory(server_binary: Path, tmp_path: Path) -> Iterator[Callable[..., Pane]]:
    if shutil.which("tmux") is None:
        pytest.skip("tmux not found (apt-get install -y tmux) - cannot drive the curses UI")
    panes: list[Pane] = []
    env = dict(os.environ, TAT_SERVER=str(server_binary), TERM="xterm-256color")

    def start(*options: str) -> Pane:
        name = f"tat-test-{os.getpid()}-{len(panes)}"
        pane = Pane(name, [sys.executable, "-m", "tat.cli", "play", *options], env, tmp_path / f"{name}.stderr")
        panes.append(pane)
        return pane

    yield start
    for pane in panes:
        pane.stop()


def test_play_turn_based(pane_factory: Callable[..., Pane]) -> None:
    pane = pane_factory("--seed", "1")
    screen = pane.wait_for(lambda s: len(board(s)) == 13, "the 13-row board")
    rows = board(screen)
    assert rows[11][6] == "M" and all(len(r) == 13 for r in rows.values())
    assert status(screen) == (0.0, 30.0)

    pane.keys("Space")
    screen = pane.wait_for(lambda s: status(s) == (1.0, 33.0), "time 1 and gold 33 after idle")
    assert status(screen) == (1.0, 33.0)

    pane.keys("Left")
    screen = pane.wait_for(lambda s: "target [5, 6]" in s, "target moved left")
    pane.keys("h")
    screen = pane.wait_for(lambda s: board(s).get(6, "")[5:6] == "H", "house built at [5, 6]")
    assert "H[5,6] 16/16" in screen and "valid:" in screen

    pane.keys("q")
    deadline = time.monotonic() + POLL_LIMIT
    while pane.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pane.alive(), "tat play did not quit on q"


def test_play_realtime_idles(pane_factory: Callable[..., Pane]) -> None:
    pane = pane_factory("--seed", "2", "--realtime", "0.1")
    pane.wait_for(lambda s: len(board(s)) == 13, "the board")
    pane.wait_for(lambda s: (status(s) or (0, 0))[0] >= 3.0 and status(s)[1] > 30.0,
                  "time and gold advancing without keys")


def test_an_agent_plays_a_kept_version_by_itself(pane_factory: Callable[..., Pane], tmp_path: Path) -> None:
    """`tat play --agent FILE`: the network of a weights file moves by itself, p pauses."""
    from tat.bus.schemas import Weights, encode
    from tat.net.architecture import preset
    from tat.net.network import build_model, get_weights

    config = preset("tiny")
    w = get_weights(build_model(config), config, 7)
    path = tmp_path / "v7.weights"
    path.write_bytes(encode(Weights(w.version, w.fingerprint, w.arrays, train_time=120.0, learner="t.1", boot=1)))
    pane = pane_factory("--agent", str(path), "--realtime", "0.05", "--seed", "3")
    screen = pane.wait_for(lambda s: len(board(s)) == 13 and "agent v7 (tiny/policy_value, 2 training min)" in s,
                           "the board and the agent's name", limit=90.0)  # TensorFlow starts first
    assert "p pause/resume" in screen
    pane.wait_for(lambda s: (status(s) or (0, 0))[0] >= 5.0, "the agent moving by itself")
    pane.keys("p")
    paused = pane.wait_for(lambda s: "PAUSED" in s, "paused")
    time.sleep(0.5)
    assert status(pane.text()) == status(paused)  # nothing moves while paused
    pane.keys("Space")
    pane.wait_for(lambda s: status(s) != status(paused), "one move on space")
    pane.keys("q")
    deadline = time.monotonic() + POLL_LIMIT
    while pane.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pane.alive(), "tat play --agent did not quit on q"


def test_a_missing_agent_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", "import pty, sys; sys.exit(pty.spawn([sys.executable, '-m', "
                           "'tat.cli', 'play', '--agent', 'best', '--store', sys.argv[1]]) >> 8)", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "tat play --agent: no kept weights best.weights" in done.stdout and "Traceback" not in done.stdout
