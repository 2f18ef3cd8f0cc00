"""The dashboard's limits (dashboard/limits.py) against the attacks that found them (issue 27):
a slowloris beyond the global cap of connections, one client's flood, DNS rebinding through
the Host header. Real HTTP over real sockets on 127.0.0.1; an attacker's other addresses
are loopback's own (127.0.0.2 and up: all of 127.0.0.0/8 is this machine)."""
from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Iterator

import pytest

from tat.dashboard.data import DashboardData
from tat.dashboard.evals import EvalBoard
from tat.dashboard.files import load_static
from tat.dashboard.limits import MAX_PER_CLIENT, REQUEST_DEADLINE_S, allowed_hosts, host_refusal
from tat.dashboard.server import MAX_CONNECTIONS, DashboardServer
from tat.dashboard.summary import Summary

TRICKLE_S = 2.0
"""A slowloris's pace: a header line this often, well within any per-read timeout."""
MARGIN_S = 5.0
"""Seconds beyond the deadline the server gets to close what it must (two shared cores)."""


@pytest.fixture
def port() -> Iterator[int]:
    """A dashboard on a free loopback port. These tests ask for the page and /api only,
    which read no bus state: no zenoh session behind it."""
    data = DashboardData("limits", "expire", Summary(), None, EvalBoard("limits", "expire"))  # type: ignore[arg-type]
    server = DashboardServer(("127.0.0.1", 0), data, load_static())
    threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()  # a quick shutdown
    try:
        yield server.server_address[1]
    finally:
        server.shutdown()
        server.server_close()


def connect(port: int, source: str = "127.0.0.1") -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=5, source_address=(source, 0))


def read_all(sock: socket.socket) -> bytes:
    """Everything the server sends on `sock` until it closes (or resets) the connection."""
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except ConnectionResetError:
        pass
    return data


def read_answer(sock: socket.socket) -> tuple[int, bytes]:
    """(status, body) of the answer on `sock`, read until the server closes; status 0 when
    the server reset the connection before answering (a refused request it never read)."""
    head, _, body = read_all(sock).partition(b"\r\n\r\n")
    return (int(head.split()[1]) if head else 0), body


def ask(port: int, headers: str, source: str = "127.0.0.1", line: str = "GET /api HTTP/1.1") -> tuple[int, bytes]:
    """(status, body) of one request: `line`, then `headers` (each ending in CRLF)."""
    with connect(port, source) as sock:
        sock.sendall(f"{line}\r\n{headers}Connection: close\r\n\r\n".encode())
        return read_answer(sock)


def get(port: int, source: str = "127.0.0.1") -> int:
    return ask(port, f"Host: 127.0.0.1:{port}\r\n", source)[0]


def cut_off(sock: socket.socket) -> bool:
    """Whether the server has closed `sock` (an answer it sent before is read and dropped)."""
    if not select.select([sock], [], [], 0)[0]:
        return False
    try:
        return sock.recv(65536) == b""
    except OSError:
        return True


# === Slowloris =========================================================================

def test_a_slowloris_beyond_the_global_cap_locks_nobody_out_past_the_deadline(port: int) -> None:
    """More connections than the server serves, from enough addresses that the per-client
    cap does not stop them, each trickling header lines: everyone else is refused 503 until
    the deadline cuts them all off, then served."""
    attackers = []
    started = time.monotonic()  # no attacker's deadline runs from before this
    for i in range(MAX_CONNECTIONS + 8):
        sock = connect(port, f"127.0.0.{10 + i // MAX_PER_CLIENT}")
        sock.sendall(b"GET /api HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        attackers.append(sock)
    connected = time.monotonic() - started
    try:
        refused: list[socket.socket] = []  # the 8 beyond the cap, answered 503 and closed at once
        while len(refused) < len(attackers) - MAX_CONNECTIONS and time.monotonic() < started + MARGIN_S:
            refused += [sock for sock in attackers if sock not in refused and cut_off(sock)]
            time.sleep(0.05)
        assert len(refused) == len(attackers) - MAX_CONNECTIONS
        with connect(port) as probe:  # the server holds 64 trickling connections: no place for it
            assert read_answer(probe)[0] == 503
        served, trickled, line = None, started, 0
        while served is None:
            elapsed = time.monotonic() - started
            assert elapsed < REQUEST_DEADLINE_S + MARGIN_S, "still locked out after the deadline"
            if time.monotonic() - trickled >= TRICKLE_S:
                line, trickled = line + 1, time.monotonic()
                for sock in attackers:
                    try:
                        sock.sendall(f"X-Trickle-{line}: 1\r\n".encode())
                    except OSError:
                        pass  # cut off already
            if get(port) == 200:
                served = time.monotonic() - started
            time.sleep(0.2)
        assert served >= REQUEST_DEADLINE_S, (served, connected)  # the lock-out was real until the deadline
        cutoff = time.monotonic() + MARGIN_S
        left = list(attackers)
        while left and time.monotonic() < cutoff:
            left = [sock for sock in left if not cut_off(sock)]
            time.sleep(0.1)
        assert not left, f"{len(left)} trickling connections still open {time.monotonic() - started:.1f} s in"
    finally:
        for sock in attackers:
            sock.close()


# === One client's flood ===============================================================

def test_one_client_beyond_its_cap_is_refused_while_others_are_served(port: int) -> None:
    held = [connect(port, "127.0.0.3") for _ in range(MAX_PER_CLIENT)]  # idle: each holds a slot
    try:
        with connect(port, "127.0.0.3") as extra:  # nothing sent: the refusal comes first
            status, body = read_answer(extra)
        assert status == 429 and b"connections at once from this address" in body, body
        assert get(port, "127.0.0.2") == 200  # another address
        assert get(port, "127.0.0.1") == 200
        held.pop().close()  # one place of 127.0.0.3 free again once the server sees it closed
        deadline = time.monotonic() + MARGIN_S
        while (status := get(port, "127.0.0.3")) != 200 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert status == 200
    finally:
        for sock in held:
            sock.close()


def test_a_body_is_never_read_as_the_next_request(port: int) -> None:
    smuggled = f"GET /api HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n"
    with connect(port) as sock:
        sock.sendall(f"POST /api HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: {len(smuggled)}\r\n\r\n"
                     f"{smuggled}".encode())
        data = read_all(sock)
    assert data.startswith(b"HTTP/1.1 405 ") and data.count(b"HTTP/1.1 ") == 1, data  # answered, then closed


# === The Host header ==================================================================

@pytest.mark.parametrize("host", ["127.0.0.1:{port}", "localhost:{port}", "localhost", "LocalHost:{port}",
                                  "[::1]:{port}", "127.0.0.1", "192.0.2.7:8080"])
def test_loopback_names_and_ip_addresses_are_served(port: int, host: str) -> None:
    status, body = ask(port, f"Host: {host.format(port=port)}\r\n")
    assert status == 200, body


@pytest.mark.parametrize("host", ["evil.example", "evil.example:{port}", "127.0.0.1.evil.example:{port}",
                                  "localhost.evil.example", "dashboard"])
def test_any_other_name_is_refused_421_as_dns_rebinding_would_send_it(port: int, host: str) -> None:
    for line in ("GET /api HTTP/1.1", "GET / HTTP/1.1", "POST /api HTTP/1.1", "GET /api HTTP/1.0"):
        status, body = ask(port, f"Host: {host.format(port=port)}\r\n", line=line)
        assert status == 421 and b"is not this dashboard" in body and b"\n" not in body, (line, body)


@pytest.mark.parametrize("headers, says", [("", b"must have a Host header"),
                                           ("Host: localhost\r\nHost: evil.example\r\n", b"2 Host headers"),
                                           ("Host: a:b\r\n", b"malformed Host header")])
def test_a_missing_doubled_or_malformed_host_is_400(port: int, headers: str, says: bytes) -> None:
    status, body = ask(port, headers)
    assert status == 400 and says in body, body


def test_http_1_0_needs_no_host(port: int) -> None:
    assert ask(port, "", line="GET /api HTTP/1.0")[0] == 200


def test_the_configured_host_is_allowed_and_a_wildcard_adds_no_name() -> None:
    assert host_refusal(["gpu-box:8080"], "HTTP/1.1", allowed_hosts("GPU-box")) is None
    assert host_refusal(["gpu-box:8080"], "HTTP/1.1", allowed_hosts("127.0.0.1")) is not None
    assert allowed_hosts("0.0.0.0") == allowed_hosts("[::]") == allowed_hosts("") == {"localhost"}
