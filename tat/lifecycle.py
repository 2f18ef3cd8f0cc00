"""Process lifecycle shared by the long-running commands: logging setup and clean stops.

A service's `main` calls `configure_logging()` and `stop_on_signals()`, then runs its loop
until the returned event is set. The loop polls the event (never blocks forever), so
SIGTERM and SIGINT end it within one poll interval and the service closes its session and
files in its own `finally` blocks.
"""
from __future__ import annotations

import logging
import signal
import threading

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s"


def configure_logging(verbose: int = 0) -> None:
    """INFO by default, DEBUG with -v; a no-op if the root logger is already configured."""
    logging.basicConfig(level=logging.DEBUG if verbose > 0 else logging.INFO, format=LOG_FORMAT)


def stop_on_signals(signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)) -> threading.Event:
    """An event set by the first of `signals` (must be called from the main thread)."""
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        logging.getLogger(__name__).info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    for s in signals:
        signal.signal(s, handler)
    return stop
