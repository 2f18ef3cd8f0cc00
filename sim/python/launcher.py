"""Start and stop a local `tat-server` process.

Tests, the Gymnasium env and `tat play` all need a private simulator they can seed; this
module owns the one way to launch it: `--port 0` so the OS picks a free port, which the server
prints as the first line of stdout. Output after that line is drained by a daemon thread —
otherwise a chatty server would block on a full pipe — and the last lines are kept for error
messages.
"""
from __future__ import annotations

import atexit
import os
import selectors
import shutil
import subprocess
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

ENV_BINARY = "TAT_SERVER"
REPO_ROOT = Path(__file__).resolve().parents[2]  # sim/python/launcher.py -> repo
DEFAULT_BINARY = REPO_ROOT / "sim" / "build" / "tat-server"


class ServerNotFoundError(FileNotFoundError):
    """The tat-server binary is not built (or TAT_SERVER points nowhere)."""


class ServerError(RuntimeError):
    """The server failed to start or died; the message carries its last output."""


def find_binary(binary: str | os.PathLike[str] | None = None) -> Path:
    """Locate tat-server: the argument, then $TAT_SERVER, then sim/build/, then $PATH."""
    candidates: list[tuple[str, Path]] = []
    if binary is not None:
        candidates.append(("argument", Path(binary)))
    elif os.environ.get(ENV_BINARY):
        candidates.append((f"${ENV_BINARY}", Path(os.environ[ENV_BINARY])))
    else:
        candidates.append(("repo", DEFAULT_BINARY))
        on_path = shutil.which("tat-server")
        if on_path:
            candidates.append(("PATH", Path(on_path)))
    for _, path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    tried = ", ".join(f"{path} ({origin})" for origin, path in candidates)
    raise ServerNotFoundError(
        f"tat-server not found (tried {tried}). Build it with `make -C {REPO_ROOT / 'sim'}` "
        f"or point ${ENV_BINARY} at the binary."
    )


def _number(value: float) -> str:
    """Shortest exact text for a float option ("1" rather than "1.0", "0.1" stays "0.1")."""
    value = float(value)
    return str(int(value)) if value.is_integer() else repr(value)


SPARE_CONNECTIONS = 8
"""Connections a private server allows beyond its owner's count (a reconnect, a probe)."""


@dataclass(frozen=True)
class ServerConfig:
    """Options passed to tat-server; None leaves the server's default."""

    dt: float | None = None
    """Simulated seconds per step (server default 1.0)."""
    seed: int | None = None
    """PRNG seed; None = OS entropy (not reproducible)."""
    max_time: float | None = None
    """Episode cut in seconds (server default 1000)."""
    host: str = "127.0.0.1"
    port: int = 0
    """0 = let the OS pick; the chosen port is read back from stdout."""
    once: bool = False
    """Exit when the first client disconnects."""
    max_connections: int | None = None
    """Connections served at once (server default 64); a process that opens one per game
    or episode sets its count here (`for_clients`)."""

    @staticmethod
    def for_clients(n: int, **options: object) -> ServerConfig:
        """The config of a private server for `n` connections at once, with a few to spare."""
        return ServerConfig(max_connections=n + SPARE_CONNECTIONS, **options)  # type: ignore[arg-type]

    def argv(self) -> list[str]:
        """Command-line options for the binary."""
        args = ["--port", str(self.port), "--host", self.host]
        if self.dt is not None:
            args += ["--dt", _number(self.dt)]
        if self.seed is not None:
            args += ["--seed", str(int(self.seed))]
        if self.max_time is not None:
            args += ["--max-time", _number(self.max_time)]
        if self.once:
            args.append("--once")
        if self.max_connections is not None:
            args += ["--max-connections", str(int(self.max_connections))]
        return args


class TatServer:
    """A tat-server subprocess; use as a context manager or call start()/stop()."""

    def __init__(
        self,
        config: ServerConfig | None = None,
        *,
        binary: str | os.PathLike[str] | None = None,
        startup_timeout: float = 10.0,
        **options: object,
    ) -> None:
        """`options` are ServerConfig fields (dt=, seed=, max_time=, once=, host=, port=)."""
        if config is not None and options:
            raise TypeError("pass either a ServerConfig or keyword options, not both")
        self.config = config or ServerConfig(**options)  # type: ignore[arg-type]
        self.binary = find_binary(binary)
        self.startup_timeout = startup_timeout
        self.port: int | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._tail: deque[str] = deque(maxlen=50)
        self._drainer: threading.Thread | None = None

    # --- lifecycle ----------------------------------------------------------------

    def start(self) -> TatServer:
        """Launch the process and wait for its port line; raise ServerError on failure."""
        if self._proc is not None:
            return self
        cmd = [str(self.binary), *self.config.argv()]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        try:
            line = self._read_first_line(self._proc.stdout)  # type: ignore[arg-type]
            self.port = int(line)
        except (ValueError, ServerError) as exc:
            self._tail.append(str(exc))
            self.stop()
            raise ServerError(f"{' '.join(cmd)} did not report a port: {self.output()}") from None
        self._drainer = threading.Thread(target=self._drain, args=(self._proc.stdout,), daemon=True)
        self._drainer.start()
        _RUNNING.add(self)
        return self

    def _read_first_line(self, stream: IO[bytes]) -> str:
        """Read stdout up to the first newline, bounded by startup_timeout."""
        deadline = time.monotonic() + self.startup_timeout
        data = b""
        fd = stream.fileno()
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while b"\n" not in data:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    raise ServerError(f"no port line within {self.startup_timeout} s (got {data!r})")
                chunk = os.read(fd, 4096)
                if not chunk:
                    raise ServerError(f"exited with {self._proc.wait()} before printing its port: {data!r}")  # type: ignore[union-attr]
                data += chunk
        first, _, rest = data.partition(b"\n")
        self._tail.extend(rest.decode(errors="replace").splitlines())
        return first.decode(errors="replace").strip()

    def _drain(self, stream: IO[bytes]) -> None:
        """Keep the pipe empty for the life of the process, remembering the last lines."""
        try:
            for line in stream:
                self._tail.append(line.decode(errors="replace").rstrip())
        except (OSError, ValueError):  # closed under us: nothing left to keep
            pass

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after `timeout`; returns the exit code (None if never started)."""
        proc, self._proc = self._proc, None
        _RUNNING.discard(self)
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout)
        drainer, self._drainer = self._drainer, None
        if drainer is not None:
            drainer.join(timeout)  # the pipe reaches EOF once the process is gone
        # Closing the pipe while the drainer still reads it is fatal at interpreter exit
        # (_enter_buffered_busy): only a finished drainer's pipe is closed here.
        if proc.stdout and (drainer is None or not drainer.is_alive()):
            proc.stdout.close()
        return proc.returncode

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit on its own (e.g. --once); raises TimeoutExpired."""
        if self._proc is None:
            raise ServerError("server is not running")
        return self._proc.wait(timeout)

    # --- state --------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """True while the process is alive."""
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        """Process id, for callers that must signal only this process."""
        return self._proc.pid if self._proc else None

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) to connect to."""
        if self.port is None:
            raise ServerError("server not started")
        return self.config.host, self.port

    def output(self) -> str:
        """The last lines the server printed (stdout and stderr), for diagnostics."""
        return "\n".join(self._tail)

    def __enter__(self) -> TatServer:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def __del__(self) -> None:
        if getattr(self, "_proc", None) is not None:
            self.stop(timeout=1.0)


_RUNNING: weakref.WeakSet[TatServer] = weakref.WeakSet()
"""Servers started and not stopped yet: stopped at interpreter exit, while threads still run
(a finaliser during shutdown would close the drainer's pipe under it and abort Python)."""


@atexit.register
def _stop_running() -> None:
    for server in list(_RUNNING):
        server.stop(timeout=1.0)
