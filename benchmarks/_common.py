"""Helpers shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

import json
import resource
import statistics
import time
from pathlib import Path

import jax


def timed(fn, repeats=5):
    """``(first, run)``: wall time of the first call (compile + run) and the median of
    ``repeats`` later calls, each blocked until ready."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return first, statistics.median(runs)


def peak_gib() -> float:
    """Peak resident memory of this process so far, GiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def write_json(out: dict, path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=1))
    print("wrote", path)


def merge_json(out: dict, path) -> None:
    """Write ``out`` into the JSON at ``path``, keeping the parts of an existing file that
    ``out`` does not replace (so that parts of a benchmark can be rerun one at a time)."""
    try:
        old = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        old = {}
    old.update(out)
    write_json(old, path)
