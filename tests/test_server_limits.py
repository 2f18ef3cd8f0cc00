"""tat-server under attack, over TCP on 127.0.0.1: a connection flood meets --max-connections,
running out of file descriptors does not make the poll loop spin, and a client pipelining
expensive rollouts delays another client by one turn, not by all of its rollouts.

The real binary, every wait bounded; CPU time is the server's own (/proc/<pid>/stat)."""
from __future__ import annotations

import os
import resource
import signal
import socket
import struct
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tat.sim.client import ServerFullError, TatClient

FIRST_OUTPUT_LEN = 23
HEADER_LEN = 13
FLAG_SPARSE, FLAG_REJECTED, FLAG_ROLLOUT = 0x02, 0x08, 0x10
IDLE, ROLLOUT_IDLE = 0x00, 0xA0
TIMEOUT_S = 5.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc for CPU times")


class Server:
    """A tat-server process: its port, its stderr (a file) and its CPU time."""

    def __init__(self, binary: Path, args: list[str], stderr_path: Path, fd_limit: int | None = None) -> None:
        def limit_fds() -> None:
            if fd_limit is not None:
                resource.setrlimit(resource.RLIMIT_NOFILE, (fd_limit, fd_limit))

        self.stderr_path = stderr_path
        with open(stderr_path, "wb") as err:
            self.proc = subprocess.Popen([str(binary), "--port", "0", *args], stdout=subprocess.PIPE, stderr=err,
                                         preexec_fn=limit_fds)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # the port, as soon as it listens
        assert line.strip().isdigit(), f"no port line: {line!r} ({self.stderr()})"
        self.port = int(line)

    def cpu_s(self) -> float:
        """User + system CPU seconds the server has used."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime: fields 14 and 15

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stop(self) -> int:
        """SIGTERM and reap; the exit code (the process is killed if it does not exit)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


@pytest.fixture
def start(server_binary: Path, tmp_path: Path) -> Iterator[Callable[..., Server]]:
    """start(*args, fd_limit=None) -> a running Server; all are stopped at the end."""
    started: list[Server] = []

    def run(*args: str, fd_limit: int | None = None) -> Server:
        server = Server(server_binary, list(args), tmp_path / f"stderr{len(started)}", fd_limit)
        started.append(server)
        return server

    yield run
    for server in started:
        server.stop()


def dial(port: int) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S)


def read_exact(sock: socket.socket, n: int) -> bytes:
    """n bytes, or fewer when the server closes first."""
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def read_reply(sock: socket.socket) -> bytes:
    """One regular output (its length from the header)."""
    head = read_exact(sock, HEADER_LEN)
    assert len(head) == HEADER_LEN, f"closed after {len(head)} bytes of a reply"
    if head[12] & FLAG_SPARSE:
        count = read_exact(sock, 2)
        rest = read_exact(sock, 3 * struct.unpack(">H", count)[0])
        return head + count + rest
    return head + read_exact(sock, 169)


def served(port: int) -> bool:
    """A new connection gets the first output and answers an idle with a regular output."""
    with dial(port) as sock:
        if len(read_exact(sock, FIRST_OUTPUT_LEN)) != FIRST_OUTPUT_LEN:
            return False
        sock.sendall(bytes([IDLE]))
        reply = read_reply(sock)
        return not reply[12] & FLAG_REJECTED and struct.unpack(">f", reply[:4])[0] == 1.0


def refused(port: int) -> bool:
    """A new connection is closed before its first output."""
    with dial(port) as sock:
        try:
            return read_exact(sock, FIRST_OUTPUT_LEN) == b""
        except ConnectionResetError:
            return True


def cpu_share(server: Server, seconds: float) -> float:
    """The server's CPU time over the next `seconds` of wall time, as a share of them."""
    cpu0, t0 = server.cpu_s(), time.monotonic()
    time.sleep(seconds)
    return (server.cpu_s() - cpu0) / (time.monotonic() - t0)


def test_connections_over_the_cap_are_refused(start: Callable[..., Server]) -> None:
    server = start("--seed", "1", "--max-connections", "3")
    kept = [dial(server.port) for _ in range(3)]
    for sock in kept:
        assert len(read_exact(sock, FIRST_OUTPUT_LEN)) == FIRST_OUTPUT_LEN
    t0 = time.monotonic()
    assert all(refused(server.port) for _ in range(100))  # a flood: each one closed at once
    elapsed = time.monotonic() - t0
    kept[0].sendall(bytes([IDLE]))  # the three served ones are untouched
    assert struct.unpack(">f", read_reply(kept[0])[:4])[0] == 1.0
    with pytest.raises(ServerFullError, match=r"refused the connection .* --max-connections"):
        TatClient("127.0.0.1", server.port, timeout=TIMEOUT_S)  # what the Python client says of it
    kept.pop().close()
    deadline = time.monotonic() + TIMEOUT_S
    while not served(server.port):  # a slot is free again once the server saw the close
        assert time.monotonic() < deadline, "no slot after a close"
        time.sleep(0.05)
    for sock in kept:
        sock.close()
    assert server.stop() == 0
    lines = [line for line in server.stderr().splitlines() if "refused" in line]
    assert 1 <= len(lines) <= 2 + elapsed, lines  # at most one a second
    assert "--max-connections 3" in lines[0]


def test_running_out_of_descriptors_does_not_spin(start: Callable[..., Server]) -> None:
    fd_limit = 20  # stdio, the signal pipe and the listener leave 14 for clients
    server = start("--seed", "1", fd_limit=fd_limit)
    clients = [dial(server.port) for _ in range(40)]  # 26 wait in the listen backlog (64)
    time.sleep(0.3)
    share = cpu_share(server, 2.0)
    assert share < 0.2, f"the server used {share:.0%} of a CPU with accept() failing"
    lines = server.stderr().splitlines()
    assert len(lines) <= 4, lines  # the fd-limit note and one line for the episode
    assert any("Too many open files" in line for line in lines), lines
    for sock in clients:  # every one gets served in turn as the others leave
        sock.close()
    deadline = time.monotonic() + TIMEOUT_S
    while not served(server.port):
        assert time.monotonic() < deadline, "not serving again after the clients left"
        time.sleep(0.05)
    assert cpu_share(server, 0.5) < 0.2
    assert server.stop() == 0
    assert len(server.stderr().splitlines()) <= 6


def test_a_client_pipelining_rollouts_delays_others_by_one_turn(start: Callable[..., Server]) -> None:
    # dt 0.2 ms: an idle rollout from s0 plays about 125,000 steps (the main building falls
    # at about 25 s), some 20 ms here; 512 of them in one read kept the other client waiting
    # 11 s before the turn budget, 10 ms with it.
    server = start("--seed", "1", "--dt", "0.0002")
    hog, other = dial(server.port), dial(server.port)
    for sock in (hog, other):
        assert len(read_exact(sock, FIRST_OUTPUT_LEN)) == FIRST_OUTPUT_LEN
    hog.sendall(bytes([ROLLOUT_IDLE]) * 512)
    time.sleep(0.1)
    t0 = time.monotonic()
    other.sendall(bytes([IDLE]))
    reply = read_reply(other)
    waited = time.monotonic() - t0
    assert struct.unpack(">f", reply[:4])[0] == pytest.approx(0.0002)
    assert waited < 1.0, f"the idle waited {waited:.1f} s behind the rollouts"
    first = read_reply(hog)  # the hog's own replies come in order, each a whole rollout
    assert first[12] & FLAG_ROLLOUT and struct.unpack(">f", first[:4])[0] > 20.0
    hog.close()  # unread replies: the server drops it within a few rollouts
    time.sleep(1.0)
    assert cpu_share(server, 1.0) < 0.2, "still playing the rollouts of a client that left"
    other.sendall(bytes([IDLE]))
    assert not read_reply(other)[12] & FLAG_REJECTED
    other.close()
    assert server.stop() == 0


def test_rollout_budget_caps_each_rollout(start: Callable[..., Server]) -> None:
    capped = start("--seed", "1", "--rollout-budget", "10")
    free = start("--seed", "1")
    returns = []
    for server in (capped, free):
        with dial(server.port) as sock:
            read_exact(sock, FIRST_OUTPUT_LEN)
            sock.sendall(bytes([ROLLOUT_IDLE, IDLE]))
            rollout, step = read_reply(sock), read_reply(sock)
            assert rollout[12] & FLAG_ROLLOUT and struct.unpack(">f", step[:4])[0] == 1.0
            returns.append(struct.unpack(">f", rollout[:4])[0])
    assert returns[0] == 10.0  # ten 1 s steps: nothing reaches the main building by t = 10
    assert returns[1] > 20.0  # to the episode's end: the idle main building falls at about 25 s


def test_a_private_server_admits_every_game_of_its_owner() -> None:
    """An actor opens one connection per game and the evaluator one per episode: their
    servers are started for that many (`ServerConfig.for_clients`), past the default cap."""
    from tat.sim.client import TatClient
    from tat.sim.launcher import ServerConfig, TatServer

    with TatServer(ServerConfig.for_clients(70, seed=1)) as server:
        clients = [TatClient(*server.address, timeout=10.0) for _ in range(70)]
        try:
            assert all(c.header is not None for c in clients)  # each read its first output
        finally:
            for c in clients:
                c.close()
