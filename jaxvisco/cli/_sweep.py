"""``jaxvisco sweep SPEC.toml --out DIR``: a thread scene run over a grid of parameters.

The spec (TOML) has three tables:

- ``[scene]``: any option of ``jaxvisco collapse``, named as its flag without the dashes
  (``nxi = 101``, ``t-end = 300``, ``fidelity = "1d"``);
- ``[sweep]``: the swept options and their values, the product of all: a list
  (``G = [0.005, 0.01]``), ``{range = [a, b], n = N}`` (N equal steps),
  ``{log = [a, b], n = N}`` (N steps equal in the logarithm) or ``{lhs = [a, b], n = N}``
  (a Latin hypercube: every ``lhs`` option takes the same N, and they are sampled jointly,
  from a fixed seed, instead of multiplied);
- ``[record]`` (optional): ``times = [...]``, the times at which h_min is tabulated;
- ``[engine]`` (optional): ``batch = N``, the points of one task (below).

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

A slender-jet scene in fixed steps (``fidelity = "1d"``, ``rtol = "off"``, on any mesh) is
run in batches instead: ``batch`` points of equal structure (model, grid, steps) in one
program under ``jax.vmap`` (:func:`jaxvisco.collapse_slender_batch`), a member whose Newton
step fails held at its last good state. Its rows add the beads of the profile
(:func:`count_beads`): ``beads_final`` at the last good state, ``beads_max`` the most that
last two stored profiles (so not the blow-up before a failed step) and ``bead_ratio_max``
the largest radius of a resolved local maximum over its col, also over two profiles
(:func:`bead_ratios`; 1 where there is none); the status is breakup where h_min reached
``h-break``, failed where a step's Newton solve failed first (fixed steps, on the fixed mesh
above all, do not follow a fast neck: adaptive steps on a moving mesh may go further),
completed otherwise. The default ``batch`` is 1 on a CPU, where one program over the batch
ran slower than its points one after another (``benchmarks/results/sweep.json``), and 32 on
an accelerator.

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

SECTIONS = ("scene", "sweep", "record", "engine")
RECORD_KEYS = ("times",)
ENGINE_KEYS = ("batch",)
# options a sweep sets itself, or that make no sense per point
RESERVED = ("out", "overwrite", "resume", "no-compile-cache", "cache-dir", "quiet")
BASE_COLUMNS = ("point", "status", "reason", "t_final", "h_min_final", "plateau",
                "breakup_time", "pinch_time", "wall_s", "folder")
BATCH_COLUMNS = ("beads_final", "beads_max", "bead_ratio_max")
LHS_SEED = 20261220
#: a bead: a local maximum of h at least this many times the col to the higher neighbouring
#: drop (the thread it sits on); grid-scale ripples of a thread are a few per cent
BEAD_RATIO = 2.0
#: ... whose cols lie at least this many grid points from it (a resolved drop)
BEAD_POINTS = 3
#: the most profiles of a batched point kept in its profiles.npz and scanned for beads
STORED_PROFILES = 101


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
    engine = dict(raw.get("engine", {}))
    bad = set(engine) - set(ENGINE_KEYS)
    if bad:
        raise CLIError(f"{path}: [engine] {sorted(bad)[0]}: unknown (it takes "
                       f"{', '.join(ENGINE_KEYS)})")
    batch = engine.get("batch")
    if batch is not None and (not isinstance(batch, int) or isinstance(batch, bool)
                              or batch < 1):
        raise CLIError(f"{path}: [engine] batch must be a positive integer, got {batch!r}")
    batched = all(_batchable(point_args(scene, p)) for p in points[:1] + points[-1:])
    if batch is not None and not batched:
        raise CLIError(f"{path}: [engine] batch applies to a slender-jet scene in fixed steps "
                       f"(fidelity = \"1d\", rtol = \"off\", a single mode)")
    if batched and batch is None:
        import jax

        batch = 1 if jax.default_backend() == "cpu" else 32
    log = [n for n in names if isinstance(sweep[n], dict) and "log" in sweep[n]]
    return {"scene": scene, "names": names, "points": points, "log": log,
            "times": [float(t) for t in times], "batch": batch if batched else None}


def point_args(scene: dict, point: dict):
    """The collapse command's arguments of one point, with the defaults of its fidelity."""
    from ._main import apply_defaults

    args = _collapse_parser().parse_args(_argv({**scene, **point}) + ["--out", "x"])
    apply_defaults(args)
    return args


def _batchable(args) -> bool:
    return (args.fidelity == "1d" and args.rtol is None and args.modes is None
            and not args.resume)


def _columns(spec):
    return (BASE_COLUMNS[:1] + tuple(spec["names"]) + BASE_COLUMNS[1:]
            + (BATCH_COLUMNS if spec.get("batch") else ())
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


def bead_ratios(h, *, min_points: int = BEAD_POINTS) -> np.ndarray:
    """The resolved local maxima of a thread profile ``h`` on the half period, from the
    mirror plane of the neck (``h[0]``) to that of the bulge (``h[-1]``, the main drop, left
    out), each as its radius over its col: the higher of the lowest radii between it and a
    larger radius on either side (mirror images included). A maximum counts only where both
    cols lie at least ``min_points`` grid points from it, so that the odd-even ripple of an
    under-resolved thread is no bead. A satellite at the neck's plane is a maximum at
    ``h[0]``; a smooth thread's ripple has a ratio within a few per cent of 1."""
    h = np.asarray(h, float)
    n = len(h)
    out = []
    for i in range(n - 1):
        left = h[i - 1] if i > 0 else h[1]
        if not (h[i] > h[i + 1] and h[i] >= left):
            continue
        higher = np.nonzero(h[i + 1:] > h[i])[0]
        span = h[i + 1:i + 1 + (higher[0] if len(higher) else n)]
        right_at, right_col = i + 1 + int(np.argmin(span)), span.min()
        higher = np.nonzero(h[:i][::-1] > h[i])[0]
        lo = i - higher[0] if len(higher) else 0
        # past h[0] the mirror image repeats the right side
        if i == 0 or (not len(higher) and h[:i].min() >= right_col):
            left_at, left_col = -right_at, right_col
        else:
            left_at, left_col = lo + int(np.argmin(h[lo:i])), h[lo:i].min()
        if min(i - left_at, right_at - i) >= min_points:
            out.append(h[i] / max(left_col, right_col))
    return np.array(out)


def count_beads(h, *, ratio: float = BEAD_RATIO) -> int:
    """The beads of a profile: the local maxima of :func:`bead_ratios` at least ``ratio``
    times their col (a drop at least that many times thicker than the thread holding it)."""
    return int(np.sum(bead_ratios(h) >= ratio))


def _batch_row(point, folder, t, h, codes, z, args, times, wall):
    """The table row and the folder (history.csv, profiles.npz, summary.json) of one
    member of a batch."""
    from .._status import NewtonResult

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    codes = np.asarray(codes)
    bad = np.nonzero(codes)[0]
    last = int(bad[0]) if len(bad) else len(codes)  # h[last]: the last good state
    hmin = h[:last + 1].min(axis=1)
    broke = np.nonzero(hmin <= args.h_break)[0]
    if len(broke):
        last = int(broke[0])
        status, reason = "breakup", f"h_min reached {args.h_break:g} at t = {t[last]:.6g}"
    elif len(bad):
        status = "failed"
        reason = (f"Newton's solve of the step to t = {t[last] + args.dt:.6g} failed "
                  f"({NewtonResult(int(codes[last])).message}) at h_min = {hmin[last]:.3g}: "
                  + ("the fixed mesh and step stop here (adaptive steps on a moving mesh, "
                     "mesh = \"thinning\", may go further)" if args.mesh == "fixed" else
                     "the fixed steps stop here (adaptive steps may go further)"))
    else:
        status, reason = "completed", f"reached t = {t[last]:.6g}"
    t, h, z, hmin = t[:last + 1], h[:last + 1], z[:last + 1], hmin[:last + 1]
    keep = np.unique(np.linspace(0, last, min(STORED_PROFILES, last + 1)).astype(int))
    ratios = [bead_ratios(h[k]) for k in keep]
    beads = np.array([int(np.sum(r >= BEAD_RATIO)) for r in ratios])
    # what lasts two stored profiles: not the blow-up of the step that failed
    lasting = np.minimum(beads[1:], beads[:-1]) if len(beads) > 1 else beads
    top = max((min(float(a.max()), float(b.max())) for a, b in zip(ratios[1:], ratios[:-1])
               if len(a) and len(b)), default=1.0)
    np.savez_compressed(out / "profiles.npz", t=t[keep], z=z[keep], h=h[keep], beads=beads)
    with open(out / "history.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "h_min", "h_neck", "h_bulge"])
        w.writerows(zip(t, hmin, h[:, 0], h[:, -1]))
    row = {**point, "status": status, "reason": reason, "t_final": float(t[-1]),
           "h_min_final": float(hmin[-1]), "beads_final": int(beads[-1]),
           "beads_max": int(lasting.max()), "bead_ratio_max": top, "wall_s": wall,
           "folder": str(out)}
    if status == "breakup":
        row["breakup_time"] = float(t[-1])
    for tq in times:
        row[f"h_min_at_{tq:g}"] = float(np.interp(tq, t, hmin)) if tq <= t[-1] else None
    (out / "summary.json").write_text(json.dumps(
        {k: v for k, v in row.items() if k != "folder"}, indent=1))
    return row


def run_batch(scene: dict, items: list, times: list, size: int = 1, cache_dir=None) -> list:
    """The points ``items`` ((point, folder) pairs) of a batched sweep, in this process:
    :func:`jaxvisco.collapse_slender_batch` on groups of ``size`` (the last group padded
    with its last point, so that every group runs the same program); their rows, in order."""
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    from .._compile_cache import enable
    from ..thread._slender import collapse_slender_batch
    from ._main import _thread_material

    if cache_dir:
        enable(cache_dir)
    rows, members = [None] * len(items), []
    for i, (point, folder) in enumerate(items):
        try:
            args = point_args(scene, point)
            members.append((i, _thread_material(args), args))
        except (CLIError, ValueError, TypeError) as e:
            rows[i] = {**point, "status": "error", "reason": str(e), "folder": folder}
    for j in range(0, len(members), size):
        group = members[j:j + size]
        mats = [m for _, m, _ in group]
        eps = [a.eps for _, _, a in group]
        pad = size - len(group)
        mats, eps = mats + mats[-1:] * pad, eps + eps[-1:] * pad
        a = group[0][2]
        n_steps = max(1, math.ceil(a.t_end / a.dt - 1e-9))
        t0 = time.perf_counter()
        try:
            T, H, C, Z = (np.asarray(x) for x in collapse_slender_batch(
                mats, eps=eps, n_xi=a.nxi, dt=a.dt, n_steps=n_steps,
                polymer_field=a.polymer_field, mesh=a.mesh))
        except (ValueError, TypeError) as e:
            for i, _, _ in group:
                rows[i] = {**items[i][0], "status": "error", "reason": str(e),
                           "folder": items[i][1]}
            continue
        wall = (time.perf_counter() - t0) / len(group)
        for b, (i, _, args) in enumerate(group):
            rows[i] = _batch_row(items[i][0], items[i][1], T[b], H[b], C[b], Z[b], args, times,
                                 wall)
    return rows


def _point_task(scene, point, folder, times, cache_dir=None):
    return [run_point(scene, point, folder, times, cache_dir)]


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
            import pyarrow.csv as pacsv
            import pyarrow.parquet as pq
        except ImportError:
            return
        table = pacsv.read_csv(self.csv)
        tmp = self.csv.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.csv.with_suffix(".parquet"))


def _tasks(spec, out: Path, done) -> list:
    """``(ks, fn, args)``, each task run as ``fn(*args, cache_dir)``: the points not yet
    done, one per task, or by groups of ``batch`` of equal options outside the material's
    values for a batched sweep."""
    todo = [(k, p, str(out / "runs" / f"{k:04d}")) for k, p in enumerate(spec["points"])
            if k not in done]
    size = spec.get("batch")
    if not size:
        return [((k,), _point_task, (spec["scene"], p, f, spec["times"])) for k, p, f in todo]
    groups = {}
    for k, p, f in todo:
        args = point_args(spec["scene"], p)
        key = (args.model, args.nxi, args.dt, args.t_end, args.polymer_field, args.mesh,
               math.isinf(float(args.lam)))
        groups.setdefault(key, []).append((k, p, f))
    tasks = []
    for members in groups.values():
        for j in range(0, len(members), size):
            chunk = members[j:j + size]
            tasks.append((tuple(k for k, _, _ in chunk), run_batch,
                          (spec["scene"], [(p, f) for _, p, f in chunk], spec["times"], size)))
    return tasks


def _error_rows(task, reason):
    ks, fn, args = task
    if fn is run_batch:
        return [(k, {**p, "status": "error", "folder": f, "reason": reason})
                for k, (p, f) in zip(ks, args[1])]
    return [(ks[0], {**args[1], "status": "error", "folder": args[2], "reason": reason})]


def _local(tasks, workers, cache_dir, say):
    """Run ``tasks`` (see :func:`_tasks`) on a pool of spawned processes; yield (k, row) as
    they end. When a worker dies the pool is started again for the tasks not yet done (those
    in flight on the other workers start over too); a task whose pool broke three times is
    recorded as an error."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pending = dict(enumerate(tasks))
    tries = dict.fromkeys(pending, 0)
    while pending:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
        futures = {pool.submit(t[1], *t[2], cache_dir): j
                   for j, t in pending.items()}
        try:
            for f in as_completed(futures):
                j = futures[f]
                rows = f.result()
                task = pending.pop(j)
                yield from zip(task[0], rows)
        except BrokenProcessPool:
            say("  a worker died: the points not yet done start again on a new pool",
                flush=True)
            for j in list(pending):
                tries[j] += 1
                if tries[j] >= 3:
                    yield from _error_rows(pending.pop(j), "its worker died three times")
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask(tasks, address, cache_dir):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise CLIError("--scheduler needs dask.distributed: pip install -e \".[sweep]\"") from None
    client = address if not isinstance(address, str) else Client(address)
    futures = {client.submit(t[1], *t[2], cache_dir, pure=False, retries=2): t
               for t in tasks}
    for f in as_completed(futures):
        yield from zip(futures[f][0], f.result())


STATUS_COLORS = {"steady": "tab:blue", "breakup": "tab:red", "completed": "tab:green",
                 "failed": "tab:gray", "singular-map": "tab:purple", "error": "black"}


def regime_map(spec, table: Table, path: Path, *, beads: bool = False) -> bool:
    """Status over the first two swept parameters (log axes where swept in logarithms), each
    point labelled with its final h_min; with ``beads``, the colour is the largest bead ratio
    of the run instead (``bead_ratio_max``, :func:`bead_ratios`) and the marker the status.
    False if fewer than two numeric parameters."""
    names = [n for n in spec["names"]
             if all(_number(r.get(n)) is not None for r in table.done.values())]
    if len(names) < 2 or not table.done:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, y = names[:2]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    rows = list(table.done.values())
    if beads:
        markers = {"completed": "o", "breakup": "X", "failed": "s", "error": "D"}
        from matplotlib.colors import LogNorm

        ratio = [_number(r.get("bead_ratio_max")) for r in rows]
        top = max([c for c in ratio if c is not None] + [2 * BEAD_RATIO])
        norm = LogNorm(vmin=1.0, vmax=top)
        for st, mk in markers.items():
            sel = [(r, c) for r, c in zip(rows, ratio) if r["status"] == st and c is not None]
            if sel:
                sc = ax.scatter([_number(r[x]) for r, _ in sel], [_number(r[y]) for r, _ in sel],
                                c=[c for _, c in sel], cmap="viridis", norm=norm, marker=mk,
                                s=50, edgecolors="k", linewidths=0.4, label=st)
        fig.colorbar(sc, ax=ax, label=f"largest bead radius / its thread's (bead: "
                                      f">= {BEAD_RATIO:g})")
        ax.set_title("beads on the half period (marker: status)")
    else:
        seen = set()
        for r in rows:
            st = r["status"]
            ax.scatter(_number(r[x]), _number(r[y]), c=STATUS_COLORS.get(st, "tab:orange"),
                       s=60, label=None if st in seen else st, edgecolors="k", linewidths=0.5)
            seen.add(st)
            h = _number(r.get("h_min_final"))
            if h is not None and len(rows) <= 64:
                ax.annotate(f"{h:.3g}", (_number(r[x]), _number(r[y])), fontsize=7,
                            xytext=(4, 4), textcoords="offset points")
        ax.set_title("status (label: final h_min)")
    for name, setter in ((x, ax.set_xscale), (y, ax.set_yscale)):
        if name in spec["log"]:
            setter("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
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
                                                                     "times", "batch")},
                                              indent=1))
    tasks = _tasks(spec, out, table.done)
    n_all, n_todo = len(spec["points"]), sum(len(t[0]) for t in tasks)
    size = spec.get("batch")
    print(f"jaxvisco sweep: {n_all} points, {n_all - n_todo} already in {table.csv}, "
          f"{n_todo} to run" + (f" in batches of {size}" if size else "") + " on "
          + (f"the cluster at {args.scheduler}" if args.scheduler else
             f"{args.workers} local workers") + (f" (compilation cache {cache})" if cache
                                                  else ""), flush=True)
    t0 = time.perf_counter()
    engine = (_dask(tasks, args.scheduler, cache) if args.scheduler else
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
    if drawn and spec.get("batch"):
        regime_map(spec, table, out / "bead_map.png", beads=True)
    failed = sum(r["status"] in ("error", "failed") for r in table.done.values())
    print(f"jaxvisco sweep: {len(table.done)} of {n_all} points in {table.csv} "
          f"({failed} failed), {wall:.1f} s" + ("; wrote regime_map.png" if drawn else "")
          + (" and bead_map.png" if drawn and spec.get("batch") else ""))
    return 0
