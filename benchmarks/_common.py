"""Helpers shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import datetime
import os
import platform
from pathlib import Path
from typing import Any


def split_counts(n: int, types: int = 3) -> tuple[int, ...]:
    """``n`` beads over ``types`` types as evenly as possible, the first types first."""
    return tuple(n // types + (1 if t < n % types else 0) for t in range(types))


def metric_row(result: Any) -> dict[str, Any]:
    """The paper's metrics and the losses of an ``oet_agents.evaluate`` result, as a dict."""
    s = result.summary
    records = result.records
    return {
        "AR": s.accuracy_rate,
        "SR": s.success_rate,
        "PI": s.path_increase,
        "PI_quartiles": s.path_increase_quartiles,
        "escapes": int(sum(r.escapes for r in records)),
        "collisions": int(sum(r.collisions for r in records)),
        "expert_SR": sum(bool(r.expert_success) for r in records) / max(len(records), 1),
    }


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or what platform knows)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return model


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    import numba
    import numpy as np

    return {
        "cpu": cpu_model(),
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }
