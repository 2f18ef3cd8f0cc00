"""What the dashboard's HTTP server refuses, and why (dashboard/README.md, "Limits").

Three defences, each against an attack found on loopback (issue 27):

* `RequestReader`: a whole-request deadline. The standard handler's timeout bounds each
  read, so a client sending one header line every 5 s (slowloris) held its thread and its
  connection slot forever, and 64 of them answered everybody else 503.
* `ClientSlots`: at most `MAX_PER_CLIENT` connections per client address, so that one
  client cannot take the server's every slot.
* `host_refusal`: the Host header must name this server. A web page on evil.example whose
  name is made to resolve to 127.0.0.1 (DNS rebinding) is same-origin with the dashboard in
  the browser, and could read its API; its requests still say `Host: evil.example`.
"""
from __future__ import annotations

import io
import ipaddress
import re
import socket
import threading
import time
from collections import Counter
from http import HTTPStatus
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from _typeshed import WriteableBuffer

REQUEST_DEADLINE_S = 10.0
"""Seconds a connection has, from when it is accepted or last answered, to deliver its whole
next request (request line and headers: the dashboard reads no body). A browser sends a
request in a millisecond; a keep-alive connection idle this long is closed too."""
MAX_PER_CLIENT = 16
"""Connections one client address holds at once. A browser opens at most 6 per server;
behind Docker's port publishing or `kubectl port-forward` every user of the host comes from
one address, so this leaves room for two browsers and a script, and a quarter of the
server's 64."""
LOOPBACK_NAMES = frozenset({"localhost"})
"""Names, besides IP addresses and the configured host, that a Host header may give."""
HOST = re.compile(r"(?P<name>\[[0-9A-Fa-f:.]+\]|[^\s:/@\[\]]+)(?::\d{1,5})?")
"""A Host header's value: a name, IPv4 address or [IPv6 address], and an optional port."""


class RequestReader(io.RawIOBase):
    """A connection's bytes, each read bounded by the deadline of the request being read.

    `start(seconds)` before each request; from then on every read waits at most until the
    deadline, however the bytes trickle in, and at the deadline raises TimeoutError (the
    handler then closes the connection, freeing its slot). Sends keep `idle_s`, the socket's
    own timeout: a client that does not read its answer is dropped after that long."""

    def __init__(self, sock: socket.socket, idle_s: float) -> None:
        self._sock, self._idle_s = sock, idle_s
        self._deadline = time.monotonic() + REQUEST_DEADLINE_S

    def start(self, seconds: float) -> None:
        self._deadline = time.monotonic() + seconds

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: WriteableBuffer) -> int:
        left = self._deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("the request was not complete by its deadline")
        self._sock.settimeout(min(left, self._idle_s))
        try:
            return self._sock.recv_into(buffer)
        finally:
            self._sock.settimeout(self._idle_s)


class ClientSlots:
    """How many connections each client address holds, at most `per_client` each."""

    def __init__(self, per_client: int = MAX_PER_CLIENT) -> None:
        self.per_client = per_client
        self._held: Counter[str] = Counter()
        self._lock = threading.Lock()

    def take(self, client: str) -> bool:
        """One more connection of `client`, or False if it holds `per_client` already."""
        with self._lock:
            if self._held[client] >= self.per_client:
                return False
            self._held[client] += 1
            return True

    def give_back(self, client: str) -> None:
        with self._lock:
            self._held[client] -= 1
            if self._held[client] <= 0:
                del self._held[client]


def allowed_hosts(bound: str) -> frozenset[str]:
    """The names a Host header may give besides IP addresses: loopback's and the host the
    server was told to listen on (`--dashboard HOST:PORT`) if that is a name, in lower case."""
    name = bound.lower().strip("[]")
    return LOOPBACK_NAMES | ({name} if name and not _is_address(name) else set())


def host_refusal(values: list[str], version: str, allowed: frozenset[str]) -> tuple[HTTPStatus, str] | None:
    """Why a request with these Host headers is refused (status, reason), or None to serve it.

    An IP address is always accepted: DNS rebinding needs a name, and a page whose origin is
    an IP address reaches only that address (the address clients on other machines use when
    the dashboard listens on 0.0.0.0, or Prometheus scraping a pod)."""
    if not values:
        if version >= "HTTP/1.1":
            return HTTPStatus.BAD_REQUEST, "an HTTP/1.1 request must have a Host header"
        return None
    if len(values) > 1:
        return HTTPStatus.BAD_REQUEST, f"{len(values)} Host headers; a request has one"
    match = HOST.fullmatch(values[0].strip())
    if match is None:
        return HTTPStatus.BAD_REQUEST, f"malformed Host header {values[0][:60]!r}"
    name = match["name"].lower().strip("[]")
    if name in allowed or _is_address(name):
        return None
    names = ", ".join(sorted(allowed))
    return (HTTPStatus.MISDIRECTED_REQUEST, f"Host {values[0][:60]!r} is not this dashboard: it answers to an IP "
            f"address or {names} (a name it does not know could be DNS rebinding)")


def _is_address(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True
