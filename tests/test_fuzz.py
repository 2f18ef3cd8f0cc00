"""The decoders' fuzzing (tests/fuzz/): every kept crash is refused with a reason, the memory a
hostile payload can cost is bounded, and a bounded coverage-guided run finds nothing new."""
from __future__ import annotations

import re
import subprocess
import sys
import tracemalloc
from pathlib import Path

import msgpack
import pytest

from tat.bus.schemas import Episode, Metrics, SchemaError, Weights, decode, decode_strict
from tat.bus.wire import SCHEMA_VERSION

FUZZ = Path(__file__).parent / "fuzz"
REGRESSIONS = sorted((FUZZ / "regressions").iterdir())
FUZZ_SECONDS = 45


def _kinds() -> list[type]:
    sys.path.insert(0, str(FUZZ))
    try:
        import decoders  # the harness's own kind table: the first byte of an input picks from it
    finally:
        sys.path.remove(str(FUZZ))
    return decoders.KINDS


@pytest.mark.parametrize("path", REGRESSIONS, ids=lambda p: p.name)
def test_every_input_a_fuzzer_crashed_on_is_refused_with_a_reason(path: Path) -> None:
    pytest.importorskip("atheris")
    data = path.read_bytes()
    kinds = _kinds()
    with pytest.raises(SchemaError):
        decode_strict(data[1:], kinds[data[0] % len(kinds)])


def test_an_array_dimension_past_numpys_limit_is_refused_before_shaping() -> None:
    """The 112-byte episode that stopped the replay: shape [0, 2**63] passed the size check
    (0 elements, 0 bytes) and numpy's reshape raised a ValueError no receiver caught."""
    doc = {"schema": SCHEMA_VERSION, "type": "episode", "id": "e", "actor": "a", "agent": "expi",
           "weights_version": 0, "actions": {"dtype": "|u1", "shape": [0, 2**63], "data": b""}}
    with pytest.raises(SchemaError, match="shape"):
        decode_strict(msgpack.packb(doc, use_bin_type=True), Episode)


def test_an_empty_array_numpy_could_not_shape_is_refused() -> None:
    """Every dimension within MAX_DIM and no data, yet past numpy's size limit: "array is too big"."""
    doc = {"schema": SCHEMA_VERSION, "type": "episode", "id": "e", "actor": "a", "agent": "expi",
           "weights_version": 0, "actions": {"dtype": "|u1", "shape": [0, 2**31, 2**31, 2**31], "data": b""}}
    with pytest.raises(SchemaError, match="shape"):
        decode_strict(msgpack.packb(doc, use_bin_type=True), Episode)


def test_a_payload_of_lists_costs_little_memory_before_it_is_refused() -> None:
    """1 MB of empty lists decoded whole was ~69 MB of Python lists; the container budget stops
    the decoder a few dozen lists in, whatever the byte bound of the kind."""
    payload = msgpack.packb([[[]] * 1000] * 1000)
    assert len(payload) < Episode.LIMITS.max_bytes
    tracemalloc.start()
    try:
        with pytest.raises(SchemaError, match="not_msgpack|too_complex"):
            decode(payload, Episode)
        with pytest.raises(SchemaError, match="too_complex"):
            decode(msgpack.packb([[[]] * 60] * 60), Episode)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2 * 1024 * 1024, f"peak {peak} bytes"


def test_each_kind_has_a_byte_bound_far_below_the_bus_limit() -> None:
    """Metrics (what the dashboard's learner decodes from anyone) and weights are bounded by
    what they hold, not by the 64 MiB of a payload."""
    assert Metrics.LIMITS.max_bytes <= 256 * 1024
    assert Weights.LIMITS.max_bytes <= 16 * 1024 * 1024
    with pytest.raises(SchemaError, match="oversized"):
        decode(b"\x80" * (Metrics.LIMITS.max_bytes + 1), Metrics)


@pytest.mark.slow
@pytest.mark.timeout(FUZZ_SECONDS + 120)
def test_a_bounded_coverage_guided_run_finds_no_crash(tmp_path: Path) -> None:
    """Atheris over every decoder for FUZZ_SECONDS from the checked-in seeds (what it finds
    goes to a scratch folder); the executions and the coverage are printed for the record."""
    pytest.importorskip("atheris")
    found = tmp_path / "found"
    found.mkdir()
    done = subprocess.run([sys.executable, str(FUZZ / "decoders.py"), f"-max_total_time={FUZZ_SECONDS}",
                           "-rss_limit_mb=2048", "-timeout=20", f"-artifact_prefix={tmp_path}/",
                           str(found), str(FUZZ / "corpus" / "decoders")],
                          capture_output=True, text=True, timeout=FUZZ_SECONDS + 90)
    log = done.stderr + done.stdout
    assert done.returncode == 0, log[-4000:]
    last = re.findall(r"#(\d+)\s+DONE\s+cov: (\d+) ft: (\d+)", log)
    assert last, log[-2000:]
    runs, cov, ft = map(int, last[-1])
    print(f"\ndecoder fuzzing: {runs} executions in {FUZZ_SECONDS} s, cov {cov}, ft {ft}, "
          f"{len(list(found.iterdir()))} new inputs")
    assert runs > 10_000 and cov > 100


def test_a_decoders_own_fault_is_refused_as_a_reason_and_told_once(monkeypatch: pytest.MonkeyPatch,
                                                                    caplog: pytest.LogCaptureFixture) -> None:
    """What a check missed still reaches a receiver as a SchemaError (its loop goes on), and the
    traceback is logged once, not once per message of a flood."""
    from tat.bus import schemas

    def broken(cls: type, f: object) -> None:
        raise KeyError("a check missing here")

    monkeypatch.setattr(schemas.EvalResult, "read", classmethod(broken))
    monkeypatch.setattr(schemas, "_FAULTS_TOLD", set())
    payload = schemas.encode(schemas.EvalResult(1, 30.0, 50, 2.0))
    for _ in range(3):
        with pytest.raises(SchemaError) as refused:
            decode(payload, schemas.EvalResult)
        assert refused.value.reason == "decoder_fault"
    assert sum("a check is missing here" in r.message for r in caplog.records) == 1
    with pytest.raises(KeyError):
        decode_strict(payload, schemas.EvalResult)
