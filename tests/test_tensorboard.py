"""`tat tensorboard` serves a run's event files: the learner's scalars, read back over HTTP."""
from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from support.bus import free_port
from tat.learner.summary import ScalarWriter

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def test_tensorboard_serves_the_runs_scalars(tmp_path: Path) -> None:
    writer = ScalarWriter(tmp_path / "tensorboard")
    for step in range(3):
        writer.write({"losses/total": 1.0 / (step + 1), "learner/version": float(step)}, step)
    writer.close()
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "tat.cli", "tensorboard", "--dir", str(tmp_path),
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    tags: dict = {}
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "losses/total" not in tags.get(".", {}):
            assert proc.poll() is None, proc.stdout.read().decode(errors="replace")
            try:
                with opener.open(f"http://127.0.0.1:{port}/data/plugin/scalars/tags", timeout=2) as resp:
                    tags = json.loads(resp.read())
            except OSError:
                pass
            time.sleep(0.5)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert {"losses/total", "learner/version"} <= set(tags.get(".", {}))


def test_no_event_files_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "tat.cli", "tensorboard", "--dir", str(tmp_path / "none")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and done.stderr.startswith("tat tensorboard: no event files")
