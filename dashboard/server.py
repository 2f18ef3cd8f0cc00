"""The learner's dashboard: a read-only web page and JSON API over HTTP (dashboard/README.md).

    dashboard = open_dashboard("127.0.0.1:8080", session, keys, agent, summary, ...)
    ...                                  # the page at http://127.0.0.1:8080/
    dashboard.close()

The HTTP server (standard library `ThreadingHTTPServer`, a thread per connection, at most
`MAX_CONNECTIONS`) answers GET and HEAD only: the page and its static files (read once at
start from dashboard/static/), /docs (dashboard/README.md, made HTML once at start, under the
same limits as every path; both `tat.dashboard.files`), and the API sections, which the `Collector` thread
(`tat.dashboard.data`) prepares every second. Nothing here runs on the training
thread, and no request can change the run. What it refuses (`tat.dashboard.limits`): more
than `MAX_PER_CLIENT` connections from one address, a request not complete within
`REQUEST_DEADLINE_S`, a Host header that is not this server's.
"""
from __future__ import annotations

import io
import json
import logging
import math
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

from tat.bus.monitor import RunMonitor
from tat.bus.wire import EPISODE_ID
from tat.dashboard.board import EpisodeShelf, EpisodeSource, NoSuchEpisode
from tat.dashboard.data import Collector, DashboardData
from tat.dashboard.evals import HISTORY_FILE, EvalBoard
from tat.dashboard.files import load_static
from tat.dashboard.limits import (
    MAX_PER_CLIENT,
    REQUEST_DEADLINE_S,
    ClientSlots,
    RequestReader,
    allowed_hosts,
    host_refusal,
)
from tat.dashboard.prometheus import CONTENT_TYPE, exposition
from tat.dashboard.series import CAPACITY
from tat.replay.client import ReplayClient
from tat.sim.address import parse_address

if TYPE_CHECKING:
    import zenoh

    from tat.bus.session import Keys
    from tat.dashboard.summary import Summary

log = logging.getLogger(__name__)

MAX_CONNECTIONS = 64
"""Connections served at once (a browser keeps about 6 open); more are answered 503 at once."""
DEFAULT_POINTS = 600
SECURITY = {"X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
            "Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:"}
API = {
    "/api": "this index",
    "/api/summary": "run, agent, headline numbers and health warnings",
    "/api/eval": "evaluation return against training hours, one line per run/agent; thesis references, baselines",
    "/api/learner": "losses, samples/s, replay ratio and weights version against training hours",
    "/api/actors": "one row per actor (stale ones marked) and their totals",
    "/api/replay": "positions stored, ingest rate, rejected episodes by reason",
    "/api/episode": "the newest finished episode; ?step=T adds state T, ?id=ID pins an episode",
}
"""The JSON API."""
TEXT_ENDPOINTS = {
    "/metrics": "every live component's newest metrics in Prometheus's text format; the names, their types "
                "and units are listed in /docs, \"/metrics for Prometheus\"",
}
"""What /api lists besides the JSON API: /metrics (`tat.dashboard.prometheus`), served apart."""
PARAMETERS = {"/api/eval": ("points",), "/api/learner": ("points",), "/api/actors": ("points",),
              "/api/replay": ("points",), "/api/episode": ("step", "id")}


class BadRequest(ValueError):
    """A query parameter the endpoint does not take, or a bad value (answered 400)."""


def json_safe(value: Any) -> Any:
    """`value` with every NaN or infinity replaced by None (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


# === The API ============================================================================

def _integer(name: str, text: str, lo: int, hi: int) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise BadRequest(f"{name} must be an integer, got {text[:40]!r}") from None
    if not lo <= value <= hi:
        raise BadRequest(f"{name} must be in [{lo}, {hi}], got {value}")
    return value


def parse_query(path: str, query: str) -> dict[str, str]:
    """The query parameters, each at most once and known to the endpoint, else BadRequest."""
    try:
        params = parse_qs(query, keep_blank_values=True, strict_parsing=bool(query), max_num_fields=8)
    except ValueError as exc:
        raise BadRequest(f"malformed query string: {exc}") from None
    allowed = PARAMETERS.get(path, ())
    for name, values in params.items():
        if name not in allowed:
            takes = f"takes {', '.join(allowed)}" if allowed else "takes no parameters"
            raise BadRequest(f"unknown parameter {name[:40]!r}: {path} {takes}")
        if len(values) > 1:
            raise BadRequest(f"parameter {name!r} given {len(values)} times")
    return {k: v[0] for k, v in params.items()}


def answer(data: DashboardData, path: str, params: dict[str, str]) -> dict[str, Any]:
    """The JSON document of API `path` (KeyError: no such endpoint, BadRequest, NoSuchEpisode)."""
    if path == "/api":
        return {"endpoints": {**API, **TEXT_ENDPOINTS}, "parameters": {k: list(v) for k, v in PARAMETERS.items()},
                "docs": "/docs"}
    if path == "/api/episode":
        step = None if "step" not in params else _integer("step", params["step"], 0, 10**9)
        episode_id = params.get("id")
        if episode_id is not None and not EPISODE_ID.fullmatch(episode_id):
            raise BadRequest(f"id {episode_id[:40]!r} is not an episode id")
        try:
            return data.shelf.document(episode_id, step)
        except ValueError as exc:
            raise BadRequest(str(exc)) from None
    if path not in API:
        raise KeyError(path)
    name = path.removeprefix("/api/")
    points = _integer("points", params["points"], 2, CAPACITY) if "points" in params else DEFAULT_POINTS
    return data.section(name, points)


class Handler(BaseHTTPRequestHandler):
    """GET and HEAD of the page, its files and the API; every other method is 405."""

    server: DashboardServer
    server_version = "tat-dashboard"
    protocol_version = "HTTP/1.1"
    timeout = 10.0
    """Seconds a send may take (a client that does not read its answer does not hold a thread);
    reading a request has `REQUEST_DEADLINE_S` in all (`RequestReader`)."""

    def setup(self) -> None:
        super().setup()
        self.rfile.close()  # the standard reader, replaced by one under the request's deadline
        self._reader = RequestReader(self.connection, self.timeout)
        self.rfile = io.BufferedReader(self._reader)

    def handle_one_request(self) -> None:
        self._reader.start(REQUEST_DEADLINE_S)
        super().handle_one_request()

    def parse_request(self) -> bool:
        """The standard parsing, then the Host check (`host_refusal`). A request announcing a
        body is answered and its connection closed: the dashboard reads no body, and what is
        left of it must not be taken for the next request."""
        if not super().parse_request():
            return False
        if self.headers.get("Content-Length", "0").strip() != "0" or "Transfer-Encoding" in self.headers:
            self.close_connection = True
        refused = host_refusal(self.headers.get_all("Host", []), self.request_version, self.server.hosts)
        if refused is not None:
            self.close_connection = True
            self._send(refused[0], _error(refused[1]), "application/json", self.command != "HEAD")
            return False
        return True

    def do_GET(self) -> None:
        self._serve(body=True)

    def do_HEAD(self) -> None:
        self._serve(body=False)

    def _not_allowed(self) -> None:
        self._send(HTTPStatus.METHOD_NOT_ALLOWED, _error("the dashboard is read-only: GET and HEAD only"),
                   "application/json", extra={"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = _not_allowed

    def _serve(self, body: bool) -> None:
        url = urlsplit(self.path)
        path = url.path
        try:
            if path == "/metrics":
                if url.query:
                    raise BadRequest("/metrics takes no parameters")
                self._send(HTTPStatus.OK, exposition(self.server.data.monitor, self.server.data.run), CONTENT_TYPE,
                           body)
            elif path in API:
                doc = answer(self.server.data, path, parse_query(path, url.query))
                content = json.dumps(json_safe(doc), separators=(",", ":"), allow_nan=False).encode()
                self._send(HTTPStatus.OK, content, "application/json", body)
            elif path in self.server.files:
                content, kind = self.server.files[path]
                self._send(HTTPStatus.OK, content, kind, body)
            else:
                raise KeyError(path)
        except KeyError:
            self._send(HTTPStatus.NOT_FOUND, _error(f"no such page: {path[:100]}; the API is listed at /api"),
                       "application/json", body)
        except NoSuchEpisode as exc:
            self._send(HTTPStatus.NOT_FOUND, _error(str(exc)), "application/json", body)
        except BadRequest as exc:
            self._send(HTTPStatus.BAD_REQUEST, _error(str(exc)), "application/json", body)
        except Exception:
            log.warning("dashboard: %s failed", path[:100], exc_info=True)
            self._send(HTTPStatus.INTERNAL_SERVER_ERROR, _error("internal error (see the learner's log)"),
                       "application/json", body)

    def _send(self, status: HTTPStatus, content: bytes, kind: str, body: bool = True,
              extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(content)))
        self.send_header("Cache-Control", "no-store" if kind == "application/json" else "no-cache")
        if self.close_connection:
            self.send_header("Connection", "close")
        for k, v in {**SECURITY, **(extra or {})}.items():
            self.send_header(k, v)
        self.end_headers()
        if body:
            self.wfile.write(content)

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        log.debug("dashboard %s: " + format, self.address_string(), *args)


def _error(text: str) -> bytes:
    return json.dumps({"error": text}).encode()


def _refusal(status: HTTPStatus, text: str = "") -> bytes:
    """A whole answer, sent on a connection refused before its request is read."""
    body = _error(text) if text else b""
    kind = "Content-Type: application/json\r\n" if text else ""
    return (f"HTTP/1.1 {status.value} {status.phrase}\r\n{kind}Content-Length: {len(body)}\r\n"
            "Connection: close\r\n\r\n").encode() + body


FULL = _refusal(HTTPStatus.SERVICE_UNAVAILABLE)
"""The answer beyond `MAX_CONNECTIONS`."""
TOO_MANY_FROM_CLIENT = _refusal(HTTPStatus.TOO_MANY_REQUESTS,
                                f"more than {MAX_PER_CLIENT} connections at once from this address")
"""The answer to a client address beyond `MAX_PER_CLIENT`."""


# === The server ==========================================================================

class DashboardServer(ThreadingHTTPServer):
    """A threading HTTP server over one DashboardData, with caps on connections: in all, and
    per client address (`ClientSlots`). A connection beyond either is answered at once and
    closed, before anything of it is read: it never waits for, nor takes, another's slot."""

    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = MAX_CONNECTIONS
    """Connections the kernel holds until the accept loop takes them (socketserver's 5 would
    leave a burst waiting for SYN retransmits instead of being answered, or refused, at once)."""

    def __init__(self, address: tuple[str, int], data: DashboardData, files: dict[str, tuple[bytes, str]]) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.data, self.files = data, files
        self.hosts = allowed_hosts(address[0])
        """Names a request's Host may give besides an IP address (`host_refusal`)."""
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._clients = ClientSlots(MAX_PER_CLIENT)
        super().__init__(address, Handler)

    def process_request(self, request: Any, client_address: Any) -> None:
        client = client_address[0]
        if not self._clients.take(client):
            self._refuse(request, TOO_MANY_FROM_CLIENT)
            return
        if not self._slots.acquire(blocking=False):
            self._clients.give_back(client)
            self._refuse(request, FULL)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:  # no thread started: nothing else gives the slots back
            self._slots.release()
            self._clients.give_back(client)
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()
            self._clients.give_back(client_address[0])

    def _refuse(self, request: socket.socket, reply: bytes) -> None:
        try:
            request.sendall(reply)
        except OSError:
            pass
        self.shutdown_request(request)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = host.decode() if isinstance(host, bytes) else str(host)
        return f"http://{f'[{host}]' if ':' in host else host}:{port}/"


class Dashboard:
    """The running dashboard of one learner: bus listeners, collector and HTTP server."""

    def __init__(self, server: DashboardServer, collector: Collector, closers: list) -> None:
        self.server, self.collector, self._closers = server, collector, closers
        self._thread = threading.Thread(target=server.serve_forever, name="dashboard-http", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.collector.close()
        for close in reversed(self._closers):
            close()


def open_dashboard(address: str, session: zenoh.Session, keys: Keys, agent: str, summary: Summary,
                   learner_id: str = "0", history_dir: Path | None = None, interval: float = 1.0) -> Dashboard:
    """Listen on `address` (OSError if it cannot) and serve the run of `keys` from now on."""

    files = load_static()
    monitor = RunMonitor(session, keys)
    evals = EvalBoard(keys.run, agent, None if history_dir is None else history_dir / HISTORY_FILE)
    closers: list = [monitor.close]
    try:
        evals.listen(session)
        closers.append(evals.close)
        data = DashboardData(keys.run, agent, summary, monitor, evals, EpisodeShelf(),
                             EpisodeSource(ReplayClient(session, keys, timeout=2.0)), learner_id=learner_id)
        server = DashboardServer(parse_address(address), data, files)
    except BaseException:
        for close in reversed(closers):
            close()
        raise
    collector = Collector(data, interval).start()
    return Dashboard(server, collector, closers)
