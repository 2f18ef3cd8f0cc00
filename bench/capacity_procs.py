"""The CPU and memory of the ramp's processes, read from /proc: one sample of a process, and
the figures of a window between two samples."""
from __future__ import annotations

import os


def proc_sample(pid: int) -> tuple[int, float]:
    """(utime + stime jiffies, resident MB) of one process; (0, 0) once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/status") as f:
            rss = next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
    except OSError:
        return 0, 0.0
    return int(fields[11]) + int(fields[12]), rss / 1024


def cpu_figures(before: dict[str, list[tuple[int, float]]], after: dict[str, list[tuple[int, float]]],
                seconds: float) -> dict[str, dict[str, float]]:
    """Per process group: % of one core over the window (total, and the busiest process) and RSS MB."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for name in before:
        pct = [100 * (a[0] - b[0]) / tick / seconds for a, b in zip(after[name], before[name])]
        out[name] = {"cpu": sum(pct), "cpu_max": max(pct), "rss_mb": sum(a[1] for a in after[name])}
    return out
