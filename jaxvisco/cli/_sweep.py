"""``jaxvisco sweep SPEC.toml --out DIR``: a thread scene run over a grid of parameters.

The spec (TOML) has three tables:

- ``[scene]``: any option of ``jaxvisco collapse``, named as its flag without the dashes
  (``nxi = 101``, ``t-end = 300``, ``fidelity = "1d"``);
- ``[sweep]``: the swept options and their values, the product of all: a list
  (``G = [0.005, 0.01]``), ``{range = [a, b], n = N}`` (N equal steps),
  ``{log = [a, b], n = N}`` (N steps equal in the logarithm) or ``{lhs = [a, b], n = N}``
  (a Latin hypercube: every ``lhs`` option takes the same N, and they are sampled jointly,
  from a fixed seed, instead of multiplied);
- ``[record]`` (optional): ``times = [...]``, the times at which h_min is tabulated.

Every point is a ``collapse`` run in its own folder ``DIR/runs/NNNN`` (history.csv,
summary.json, figures, checkpoints). Its row goes into ``DIR/results.csv`` as soon as it ends
(and ``DIR/results.parquet`` where pyarrow is installed): the swept values, status, reason,
t_final, h_min_final, the plateau (h_min of a steady run), the breakup time, the pinch time,
h_min at the recorded times (empty beyond the run's end) and the wall time. A sweep started
again with the same ``--out`` skips the points already in the table; a point that failed is
kept with its status and message and not run again. A worker that dies loses its current
point only: the pool is started again and the point rerun. Each worker runs many points, so a
structure (model, grid, fidelity) compiles once per worker; the persistent compilation cache
shares the programs between workers and sweeps.

Engines: a pool of ``--workers`` spawned processes (default: the number of cores), or with
``--scheduler ADDRESS`` a ``dask.distributed`` cluster (``pip install -e ".[sweep]"``).
"""

import csv
import itertools
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from ._util import CLIError

SECTIONS = ("scene", "sweep", "record")
RECORD_KEYS = ("times",)
# options a sweep sets itself, or that make no sense per point
RESERVED = ("out", "overwrite", "resume", "no-compile-cache", "cache-dir", "quiet")
BASE_COLUMNS = ("point", "status", "reason", "t_final", "h_min_final", "plateau",
                "breakup_time", "pinch_time", "wall_s", "folder")
LHS_SEED = 20261220


def _collapse_parser():
    from ._main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices["collapse"]


def _flags():
    """The collapse command's options: name without dashes -> argparse action."""
    out = {}
    for a in _collapse_parser()._actions:
        for s in a.option_strings:
            if s.startswith("--"):
                out[s[2:]] = a
    return out


def _argv(options: dict) -> list:
    argv = []
    for k, v in options.items():
        if isinstance(v, bool):
            if v:
                argv.append(f"--{k}")
            continue
        argv += [f"--{k}", str(v)]
    return argv


def _values(name, spec):
    """The values of one swept option (list, range or log); ``("lhs", lo, hi, n)`` for a Latin
    hypercube entry."""
    if isinstance(spec, list):
        if not spec:
            raise CLIError(f"[sweep] {name}: an empty list")
        for v in spec:
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise CLIError(f"[sweep] {name}: values must be numbers or strings, got "
                               f"{v!r}")
        return list(spec)
    if not isinstance(spec, dict):
        raise CLIError(f"[sweep] {name}: expected a list or a table {{range|log|lhs = [a, b], "
                       f"n = N}}, got {spec!r}")
    kinds = [k for k in ("range", "log", "lhs") if k in spec]
    extra = set(spec) - {"range", "log", "lhs", "n"}
    if len(kinds) != 1 or extra or "n" not in spec:
        raise CLIError(f"[sweep] {name}: a table needs one of range, log, lhs and n "
                       + (f"(unknown key {sorted(extra)[0]!r})" if extra else ""))
    kind, ends, n = kinds[0], spec[kinds[0]], spec["n"]
    if (not isinstance(ends, list) or len(ends) != 2
            or not all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in ends)):
        raise CLIError(f"[sweep] {name}: {kind} takes two numbers [a, b], got {ends!r}")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise CLIError(f"[sweep] {name}: n must be a positive integer, got {n!r}")
    a, b = float(ends[0]), float(ends[1])
    if kind == "log" and not (a > 0 and b > 0):
        raise CLIError(f"[sweep] {name}: log needs positive ends, got [{a:g}, {b:g}]")
    if kind == "range":
        return list(np.linspace(a, b, n)) if n > 1 else [a]
    if kind == "log":
        return list(np.geomspace(a, b, n)) if n > 1 else [a]
    return ("lhs", a, b, n)


def read_sweep_spec(path: Path) -> dict:
    """The checked spec: ``scene`` (options), ``names`` (swept, in order), ``points`` (one
    dict of swept values per point), ``log`` (the names swept in logarithms) and
    ``times``."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise CLIError(f"cannot read {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise CLIError(f"{path}: not valid TOML: {e}") from None
    unknown = set(raw) - set(SECTIONS)
    if unknown:
        raise CLIError(f"{path}: unknown table [{sorted(unknown)[0]}] (a sweep spec has "
                       f"[scene], [sweep] and [record])")
    for s in SECTIONS:
        if s in raw and not isinstance(raw[s], dict):
            raise CLIError(f"{path}: {s} must be a table ([{s}])")
    flags = _flags()
    scene = dict(raw.get("scene", {}))
    sweep = dict(raw.get("sweep", {}))
    if not sweep:
        raise CLIError(f"{path}: [sweep] names no parameter")
    for table, items in (("scene", scene), ("sweep", sweep)):
        for k in items:
            if k in RESERVED or k not in flags or k == "help":
                raise CLIError(f"{path}: [{table}] {k}: not an option of jaxvisco collapse"
                               + (" that a sweep takes (it sets it per point)"
                                  if k in RESERVED else ""))
    both = set(scene) & set(sweep)
    if both:
        raise CLIError(f"{path}: {sorted(both)[0]} is both in [scene] and [sweep]")
    record = dict(raw.get("record", {}))
    bad = set(record) - set(RECORD_KEYS)
    if bad:
        raise CLIError(f"{path}: [record] {sorted(bad)[0]}: unknown (it takes "
                       f"{', '.join(RECORD_KEYS)})")
    times = record.get("times", [])
    if not isinstance(times, list) or not all(
            isinstance(t, (int, float)) and not isinstance(t, bool) and t >= 0 for t in times):
        raise CLIError(f"{path}: [record] times must be a list of times >= 0")
    names = list(sweep)
    values = {n: _values(n, sweep[n]) for n in names}
    lhs = [n for n in names if isinstance(values[n], tuple)]
    grid = [n for n in names if n not in lhs]
    if lhs:
        ns = {values[n][3] for n in lhs}
        if len(ns) != 1:
            raise CLIError(f"{path}: the lhs options {', '.join(lhs)} need the same n")
        n = ns.pop()
        rng = np.random.default_rng(LHS_SEED)
        cols = {}
        for name in lhs:
            _, a, b, _ = values[name]
            u = (rng.permutation(n) + rng.random(n)) / n
            cols[name] = list(a + (b - a) * u)
        lhs_rows = [{name: cols[name][i] for name in lhs} for i in range(n)]
    else:
        lhs_rows = [{}]
    points = []
    for combo in itertools.product(*[values[n] for n in grid]):
        for extra in lhs_rows:
            points.append({**dict(zip(grid, combo)), **extra})
    points = [{n: (float(p[n]) if isinstance(p[n], (float, np.floating)) else p[n])
               for n in names} for p in points]
    # every point's options parse as the collapse command's (one line for the first bad one)
    parser = _collapse_parser()
    for p in points[:1] + points[-1:]:
        argv = _argv({**scene, **p})
        try:
            parser.parse_args(argv + ["--out", "x"])
        except SystemExit:
            raise CLIError(f"{path}: the options {' '.join(argv)} are not a valid collapse "
                           f"call (see the message above)") from None
    log = [n for n in names if isinstance(sweep[n], dict) and "log" in sweep[n]]
    return {"scene": scene, "names": names, "points": points, "log": log,
            "times": [float(t) for t in times]}


def _columns(spec):
    return (BASE_COLUMNS[:1] + tuple(spec["names"]) + BASE_COLUMNS[1:]
            + tuple(f"h_min_at_{t:g}" for t in spec["times"]))


def run_point(scene: dict, point: dict, folder: str, times: list, cache_dir=None) -> dict:
    """One point of a sweep, in this process: ``jaxvisco collapse`` into ``folder``, its output
    in ``folder/log.txt``; the row of the results table (without the point's number)."""
    import contextlib

    os.environ.setdefault("JAX_ENABLE_X64", "1")
    from ._main import main

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    argv = ["collapse", *_argv({**scene, **point}), "--out", str(out), "--overwrite"]
    if cache_dir:
        argv += ["--cache-dir", str(cache_dir)]
    t0 = time.perf_counter()
    with open(out / "log.txt", "w") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        try:
            code = main(argv)
        except Exception as e:  # noqa: BLE001  (recorded as the point's failure)
            print(f"{type(e).__name__}: {e}")
            code = -1
    wall = time.perf_counter() - t0
    row = {**point, "wall_s": wall, "folder": str(out)}
    summary = out / "summary.json"
    if not summary.exists():
        lines = (out / "log.txt").read_text().strip().splitlines()
        row.update(status="error", reason=(lines[-1] if lines else f"exit code {code}"))
        return row
    s = json.loads(summary.read_text())
    row.update(status=s.get("status"), reason=s.get("reason"), t_final=s.get("t_final"),
               h_min_final=s.get("h_min_final"))
    pinch = s.get("pinch_time")
    row["pinch_time"] = None if pinch in (None, "nan") else pinch
    if row["status"] == "steady":
        row["plateau"] = row["h_min_final"]
    if row["status"] == "breakup":
        row["breakup_time"] = row["t_final"]
    if times and (out / "history.csv").exists():
        H = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
        t, h = np.atleast_1d(H["t"]), np.atleast_1d(H["h_min"])
        for tq in times:
            row[f"h_min_at_{tq:g}"] = float(np.interp(tq, t, h)) if tq <= t[-1] else None
    return row


class Table:
    """The results table: rows appended to ``results.csv`` one at a time (a whole line, then
    flushed, so an interrupted sweep leaves whole rows), mirrored to ``results.parquet``
    where pyarrow is installed."""

    def __init__(self, folder: Path, columns):
        self.csv = folder / "results.csv"
        self.columns = list(columns)
        self.done = {}
        if self.csv.exists() and self.csv.stat().st_size:
            with open(self.csv, newline="") as f:
                reader = csv.DictReader(f)
                if reader.fieldnames != self.columns:
                    raise CLIError(f"{self.csv} has the columns of another sweep; give "
                                   f"another --out")
                for r in reader:
                    self.done[int(r["point"])] = r
        else:
            with open(self.csv, "w", newline="") as f:
                csv.writer(f).writerow(self.columns)

    def add(self, k: int, row: dict) -> None:
        cells = [("" if row.get(c) is None else row.get(c)) for c in self.columns]
        cells[0] = k
        with open(self.csv, "a", newline="") as f:
            csv.writer(f).writerow(cells)
            f.flush()
            os.fsync(f.fileno())
        self.done[k] = {c: str(v) for c, v in zip(self.columns, cells)}
        self._parquet()

    def _parquet(self):
        try:
            import pyarrow as pa
            import pyarrow.csv as pacsv
            import pyarrow.parquet as pq
        except ImportError:
            return
        table = pacsv.read_csv(self.csv)
        tmp = self.csv.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.csv.with_suffix(".parquet"))
        del pa


def _local(tasks, workers, cache_dir, say):
    """Run ``tasks`` ((k, scene, point, folder, times)) on a pool of spawned processes;
    yield (k, row) as they end. When a worker dies the pool is started again for the points
    not yet done (those in flight on the other workers start over too); a point whose pool
    broke three times is recorded as an error."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pending = {t[0]: t for t in tasks}
    tries = dict.fromkeys(pending, 0)
    while pending:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
        futures = {pool.submit(run_point, *t[1:], cache_dir): k for k, t in pending.items()}
        try:
            for f in as_completed(futures):
                k = futures[f]
                row = f.result()
                del pending[k]
                yield k, row
        except BrokenProcessPool:
            say("  a worker died: the points not yet done start again on a new pool",
                flush=True)
            for k in list(pending):
                tries[k] += 1
                if tries[k] >= 3:
                    t = pending.pop(k)
                    yield k, {**t[2], "status": "error", "folder": t[3],
                              "reason": "its worker died three times"}
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask(tasks, address, cache_dir, say):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise CLIError("--scheduler needs dask.distributed: pip install -e \".[sweep]\"") from None
    client = address if not isinstance(address, str) else Client(address)
    futures = {client.submit(run_point, *t[1:], cache_dir, pure=False, retries=2): t[0]
               for t in tasks}
    for f in as_completed(futures):
        yield futures[f], f.result()


def regime_map(spec, table: Table, path: Path) -> bool:
    """Status over the first two swept parameters (log axes where swept in logarithms), each
    point labelled with its final h_min; False if fewer than two numeric parameters."""
    names = [n for n in spec["names"]
             if all(_number(r.get(n)) is not None for r in table.done.values())]
    if len(names) < 2 or not table.done:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, y = names[:2]
    colors = {"steady": "tab:blue", "breakup": "tab:red", "completed": "tab:green",
              "failed": "tab:gray", "singular-map": "tab:purple", "error": "black"}
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    seen = set()
    for r in table.done.values():
        st = r["status"]
        ax.scatter(_number(r[x]), _number(r[y]), c=colors.get(st, "tab:orange"), s=60,
                   label=None if st in seen else st, edgecolors="k", linewidths=0.5)
        seen.add(st)
        h = _number(r.get("h_min_final"))
        if h is not None:
            ax.annotate(f"{h:.3g}", (_number(r[x]), _number(r[y])), fontsize=7,
                        xytext=(4, 4), textcoords="offset points")
    for name, setter in ((x, ax.set_xscale), (y, ax.set_yscale)):
        if name in spec["log"]:
            setter("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title("status (label: final h_min)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _number(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def cmd_sweep(args) -> int:
    from .._compile_cache import enable_for_cli

    spec = read_sweep_spec(Path(args.spec))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = enable_for_cli(args)
    table = Table(out, _columns(spec))
    (out / "spec.json").write_text(json.dumps({k: spec[k] for k in ("scene", "names", "log",
                                                                     "times")}, indent=1))
    tasks = [(k, spec["scene"], p, str(out / "runs" / f"{k:04d}"), spec["times"])
             for k, p in enumerate(spec["points"]) if k not in table.done]
    n_all = len(spec["points"])
    print(f"jaxvisco sweep: {n_all} points, {n_all - len(tasks)} already in {table.csv}, "
          f"{len(tasks)} to run on "
          + (f"the cluster at {args.scheduler}" if args.scheduler else
             f"{args.workers} local workers") + (f" (compilation cache {cache})" if cache
                                                  else ""), flush=True)
    t0 = time.perf_counter()
    engine = (_dask(tasks, args.scheduler, cache, print) if args.scheduler else
              _local(tasks, args.workers, cache, print))
    try:
        for k, row in engine:
            table.add(k, row)
            shown = ", ".join(f"{n} = {row.get(n)}" for n in spec["names"])
            print(f"  point {k} ({shown}): {row.get('status')}, h_min_final "
                  f"{row.get('h_min_final')}, {row.get('wall_s', 0):.1f} s", flush=True)
    except KeyboardInterrupt:
        print(f"jaxvisco sweep: interrupted; {len(table.done)} of {n_all} points are in "
              f"{table.csv}: run the same command again to go on", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    drawn = regime_map(spec, table, out / "regime_map.png")
    failed = sum(r["status"] in ("error", "failed") for r in table.done.values())
    print(f"jaxvisco sweep: {len(table.done)} of {n_all} points in {table.csv} "
          f"({failed} failed), {wall:.1f} s" + ("; wrote regime_map.png" if drawn else ""))
    return 0
