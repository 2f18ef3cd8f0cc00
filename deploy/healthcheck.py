#!/usr/bin/env python3
"""Container health check, installed in the image as `tat-healthcheck`.

    tat-healthcheck                  the service's zenoh endpoint, from its environment:
                                     TAT_LISTEN (the router's own port) or TAT_CONNECT
    tat-healthcheck tcp HOST:PORT    a TCP connection is accepted
    tat-healthcheck http URL         an HTTP answer below 500 (the learner's dashboard)
    tat-healthcheck alive PATH SECS  the service touched PATH (its --alive-file) within SECS:
                                     its own loop turns, whatever the router does

Exit 0 healthy, 1 unhealthy: the contract of Docker's HEALTHCHECK and of Kubernetes' exec
probes. Standard library only and no `tat` import: it runs every few seconds, so it must start
in milliseconds and never load TensorFlow.
"""
from __future__ import annotations

import os
import socket
import sys
import time
import urllib.error
import urllib.request

TIMEOUT = 3.0
"""Seconds per attempt; under the 5 s timeout of the HEALTHCHECK and the probes."""
WILDCARDS = {"0.0.0.0": "127.0.0.1", "::": "::1", "[::]": "::1"}
"""A listen address on every interface is checked on loopback."""


def parse_hostport(text: str) -> tuple[str, int]:
    """("host", port) of "host:port", "[v6]:port" or a zenoh locator "tcp/host:port#meta"."""
    text = text.split("#", 1)[0].split("?", 1)[0]
    if "/" in text:
        proto, text = text.split("/", 1)
        if proto not in ("tcp", "tls", "ws"):
            raise ValueError(f"cannot probe a {proto!r} endpoint")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    host = WILDCARDS.get(host, host).strip("[]")
    return host, int(port)


def check_tcp(endpoint: str) -> str:
    """Connect once; return a description, raise OSError/ValueError when unhealthy."""
    host, port = parse_hostport(endpoint)
    with socket.create_connection((host, port), timeout=TIMEOUT):
        return f"tcp {host}:{port} accepts connections"


def check_http(url: str) -> str:
    """Any answer below 500 means the server is up (a 404 on "/" is still a running server)."""
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never via $http_proxy
    try:
        with opener.open(url, timeout=TIMEOUT) as resp:
            status = resp.status
    except urllib.error.HTTPError as exc:
        status = exc.code
    if status >= 500:
        raise OSError(f"{url} answered {status}")
    return f"{url} answered {status}"


def check_alive(path: str, max_age: str) -> str:
    """The file was touched within `max_age` seconds; raise OSError/ValueError otherwise."""
    limit = float(max_age)
    age = time.time() - os.stat(path).st_mtime
    if age > limit:
        raise OSError(f"{path} last touched {age:.0f} s ago (more than {limit:g} s): the service is stuck")
    return f"{path} touched {age:.0f} s ago"


def from_environment() -> str:
    """The router probes its own listener; every other service probes the router it uses."""
    for var in ("TAT_LISTEN", "TAT_CONNECT"):
        endpoints = [e.strip() for e in os.environ.get(var, "").split(",") if e.strip()]
        if endpoints:
            errors = []
            for endpoint in endpoints:  # healthy when any configured endpoint answers
                try:
                    return check_tcp(endpoint)
                except (OSError, ValueError) as exc:
                    errors.append(f"{endpoint}: {exc}")
            raise OSError(f"${var}: " + "; ".join(errors))
    raise ValueError("neither TAT_LISTEN nor TAT_CONNECT is set; say what to check: tcp HOST:PORT | http URL")


def main(argv: list[str]) -> int:
    """Run the check named by `argv`; print one line either way (shown by `docker inspect`)."""
    try:
        if not argv:
            print(from_environment())
        elif len(argv) == 2 and argv[0] == "tcp":
            print(check_tcp(argv[1]))
        elif len(argv) == 2 and argv[0] == "http":
            print(check_http(argv[1]))
        elif len(argv) == 3 and argv[0] == "alive":
            print(check_alive(argv[1], argv[2]))
        else:
            print(__doc__.strip(), file=sys.stderr)
            return 1  # not 2: Docker reserves exit code 2
    except (OSError, ValueError) as exc:
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
