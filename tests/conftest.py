"""Shared fixtures: the real tat-server binary (built on demand) and servers on 127.0.0.1.

No fake servers: every test that talks the protocol talks to sim/build/tat-server over TCP.
"""
from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tat.sim.launcher import DEFAULT_BINARY, REPO_ROOT, ServerNotFoundError, TatServer, find_binary

BUILD_TIMEOUT = 300


@pytest.fixture(scope="session")
def server_binary() -> Path:
    """Path of tat-server; runs `make -C sim` once if it is missing (TAT_SERVER overrides)."""
    try:
        return find_binary()
    except ServerNotFoundError:
        pass
    if shutil.which("make") is None:
        pytest.fail("tat-server is not built and `make` is not installed")
    proc = subprocess.run(
        ["make", "-C", str(REPO_ROOT / "sim")],
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT,
    )
    if proc.returncode != 0:
        pytest.fail(f"`make -C sim` failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    try:
        return find_binary()
    except ServerNotFoundError as exc:
        pytest.fail(f"`make -C sim` succeeded but {DEFAULT_BINARY} is missing: {exc}")


@pytest.fixture
def start_server(server_binary: Path) -> Iterator[Callable[..., TatServer]]:
    """Factory: start_server(seed=1, dt=1.0, max_time=..., once=...) -> running TatServer.

    Every server started is stopped at the end of the test.
    """
    started: list[TatServer] = []

    def start(**options: object) -> TatServer:
        server = TatServer(binary=server_binary, **options)
        started.append(server)
        return server.start()

    yield start
    for server in started:
        server.stop()


@pytest.fixture
def server(start_server: Callable[..., TatServer]) -> TatServer:
    """A running server with --seed 1 and the default dt."""
    return start_server(seed=1)
