"""What `tat run` prints: the status line every 10 s (`tat.bus.monitor.format_progress`) and,
when it stops, the learning curve and the summary (`tat.run_summary`)."""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tat.bus.monitor import Progress, RunMonitor, format_progress, trend
from tat.bus.schemas import EvalResult, Metrics, encode
from tat.bus.session import Keys
from tat.evaluator.results import EvalRecord, ResultStore
from tat.run_summary import CURVE_FILE, finish, stop_summary

EVALS = ((130, 38.0), (135, 39.0), (140, 40.0), (142, 44.0), (145, 42.0), (150, 41.3))


def test_the_status_line_says_time_version_evaluations_and_data_in_one_line() -> None:
    p = Progress(elapsed_s=3723.0, train_time_s=3400.0, version=152, episodes=1234, actors_live=2, actors=2,
                 playing=(150, 152), sims_per_s=3412.4, evaluations=EVALS)
    assert format_progress(p) == (
        "up 1:02:03 | trained 0:56:40 | v152 | eval v150 41.3 s, best v142 44.0 s, trend ↑ (last 3 42.4 s, "
        "3 before 39.0 s) | 1234 episodes stored | actors 2/2 on v150-152, 3412 sims/s")


def test_the_status_line_before_anything_happened() -> None:
    p = Progress(elapsed_s=12.0, train_time_s=None, version=None, episodes=0, actors_live=0, actors=2,
                 playing=(), sims_per_s=0.0, evaluations=())
    assert format_progress(p) == ("up 0:00:12 | trained - | no weights yet | no evaluation yet | "
                                  "0 episodes stored | actors 0/2 heard from")
    few = Progress(12.0, 5.0, 3, 10, 2, 2, (-1, 3), 10.0, ((1, 26.0), (2, 27.5)))
    assert format_progress(few).endswith("| v3 | eval v2 27.5 s, best v2 27.5 s | 10 episodes stored | "
                                         "actors 2/2 on v3 (1 waiting), 10 sims/s")  # no trend before six


def test_the_trend_is_level_within_the_noise_of_an_evaluation() -> None:
    assert trend([30, 30, 30, 35, 35, 35]) == ("↑", 35, 30)
    assert trend([40, 40, 40, 38, 38, 38.5]) == ("↓", 38.166666666666664, 40)
    level = trend([40, 40, 40, 40.5, 39.8, 40.4])
    assert level is not None and level[0] == "→"
    assert trend([1, 2, 3, 4, 5]) is None


class FakeBus:
    """A session whose subscribers are handed samples by the test: `deliver(key, message)`."""

    class Subscriber:
        def undeclare(self) -> None:
            pass

    class Sample:
        """What RunMonitor reads of a zenoh.Sample: its key and its payload's bytes."""

        def __init__(self, key: str, data: bytes) -> None:
            self.key_expr, self.payload, self.data = key, self, data

        def to_bytes(self) -> bytes:
            return self.data

    def __init__(self) -> None:
        self.handlers: list[tuple[str, Callable[[Any], None]]] = []

    def declare_subscriber(self, key: str, handler: Callable[[Any], None]) -> Subscriber:
        self.handlers.append((key, handler))
        return self.Subscriber()

    def deliver(self, key: str, message: Metrics | EvalResult) -> None:
        sample = self.Sample(key, encode(message))
        for pattern, handler in self.handlers:
            if key == pattern or pattern.endswith("*") and key.startswith(pattern.rstrip("*")):  # enough here
                handler(sample)


def test_the_line_reads_the_bus_and_counts_the_evaluations_before_a_resume() -> None:
    keys, bus = Keys("r"), FakeBus()
    monitor = RunMonitor(bus, keys)  # type: ignore[arg-type]
    now = time.time()
    for component, i, values in [("learner", "0", {"learner/version": 9.0, "learner/train_time": 600.0}),
                                 ("replay", "0", {"replay/episodes": 40.0}),
                                 ("actor", "actor-0", {"actor/weights_version": 9.0, "selfplay/sims_per_s": 100.0}),
                                 ("actor", "actor-1", {"actor/weights_version": 8.0, "selfplay/sims_per_s": 50.0})]:
        bus.deliver(f"{keys.root}/metrics/{component}/{i}", Metrics(component, i, values, now))
    bus.deliver(keys.eval(8), EvalResult(8, 33.0, 50, 20.0, 550.0))
    p = monitor.progress(90.0, earlier={2: 35.0, 1: 30.0})  # stored before this start: the bus will not say them
    assert (p.version, p.train_time_s, p.episodes, p.playing, p.sims_per_s) == (9, 600.0, 40, (8, 9), 150.0)
    assert p.evaluations == ((1, 30.0), (2, 35.0), (8, 33.0))
    assert monitor.status_line(90.0, {2: 35.0, 1: 30.0}) == (
        "up 0:01:30 | trained 0:10:00 | v9 | eval v8 33.0 s, best v2 35.0 s | 40 episodes stored | "
        "actors 2/2 on v8-9, 150 sims/s")
    monitor.close()


def record(run: str, version: int, mean: float, minutes: float) -> EvalRecord:
    return EvalRecord(run, version, mean, 6.0, mean - 10, mean + 10, 50, 1000, minutes * 60.0, 20.0, 0.0)


def small_store(root: Path) -> None:
    store = ResultStore(root / "eval")
    for i, mean in enumerate([25.0, 28.0, 31.0, 36.5, 38.0, 41.0, 40.0, 44.5]):
        store.add(record("r", 10 * i, mean, 1.5 * i))
    store.add(record("someone-else", 1, 99.0, 1.0))  # another run's, in the same file: not this one's
    store.close()


def test_the_stop_summary_of_a_run_with_evaluations(tmp_path: Path) -> None:
    root = tmp_path / "r"
    small_store(root)
    text = finish("r", root, 3723.0)
    assert (root / CURVE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = text.splitlines()
    assert lines[0] == "run 'r' stopped after 1:02:03 of wall time (this start)"
    assert lines[1].startswith("evaluations: 8 versions over 10 training minutes; best 44.5 s (v70 at 10 min); "
                               "mean of the last three 41.8 s")
    assert ">= 37 s: first at 6 min, held from 6 min" in lines[2]
    assert lines[3] == "the last three: v50 41.0 s, v60 40.0 s, v70 44.5 s"
    assert f"  curve:       {root / CURVE_FILE}" in lines
    assert f"  export the best weights: tat export --run r --dir {root} --version best --out exported-r" in lines
    assert f"  TensorBoard:             tat tensorboard --run r --dir {root}" in lines
    assert len(lines) <= 24  # one screen


def test_the_stop_summary_in_the_default_directory_names_the_run_only() -> None:
    records = [record("r", 10, 30.0, 2.0), record("r", 0, 26.0, 0.0)]  # any order
    assert stop_summary("r", Path("runs/r"), records, Path("runs/r/curve.png"), 65.0) == "\n".join([
        "run 'r' stopped after 0:01:05 of wall time (this start)",
        "evaluations: 2 versions over 2 training minutes; best 30.0 s (v10 at 2 min); mean of the last three "
        "28.0 s, of the second half's 1 30.0 s",
        "             >= 30 s: first at 2 min, held from 2 min, >= 37 s: not reached",
        "the last three: v0 26.0 s, v10 30.0 s",
        "  curve:       runs/r/curve.png",
        "  settings:    runs/r/run.json",
        "  evaluations: runs/r/eval",
        "  logs:        runs/r/logs",
        "  tensorboard: runs/r/tensorboard",
        "  export the best weights: tat export --run r --version best --out exported-r",
        "  every evaluation:        tat eval --report --run r",
        "  TensorBoard:             tat tensorboard --run r",
        "  resume:                  tat run --dir runs/r"])


def test_without_evaluations_the_summary_says_so_and_draws_nothing(tmp_path: Path) -> None:
    root = tmp_path / "new"
    text = finish("new", root, 30.0)
    assert "no evaluations yet" in text and "no curve written" in text
    assert "tat export" not in text and "curve:" not in text and not (root / CURVE_FILE).exists()
    ResultStore(root / "eval").close()  # the evaluator started but stored nothing
    assert "no evaluations yet" in finish("new", root, 30.0) and not (root / CURVE_FILE).exists()
