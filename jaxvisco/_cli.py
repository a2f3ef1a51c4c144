"""The ``jaxvisco`` command line: ``jaxvisco rheometry`` (demo), ``jaxvisco fit``,
``jaxvisco equilibrium`` (the elastic thread) and ``jaxvisco collapse`` (its dynamics, method I
or II)."""

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MODELS = {
    "oldroyd-b": ("OldroydB", ("G", "lam", "eta_s")),
    "ucm": ("OldroydB", ("G", "lam", "eta_s")),
    "oldroyd-a": ("OldroydA", ("G", "lam", "eta_s")),
    "lcm": ("OldroydA", ("G", "lam", "eta_s")),
    "fene-p": ("FENEP", ("G", "lam", "L", "eta_s")),
    "fene-cr": ("FENECR", ("G", "lam", "L", "eta_s")),
    "giesekus": ("Giesekus", ("G", "lam", "alpha", "eta_s")),
    "johnson-segalman": ("JohnsonSegalman", ("G", "lam", "a", "eta_s")),
}
DEFAULTS = {"G": 1.0, "lam": 1.0, "eta_s": 0.0, "L": 10.0, "alpha": 0.3, "a": 0.8}
# a starting value for a fitted parameter whose default sits on its bound
FIT_START = {"eta_s": 0.1}


class CLIError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``jaxvisco collapse: error: argument --lam: ...``)."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)


class _Store(argparse._StoreAction):
    """The store action that also records which flags the user typed (``args._given``):
    a flag that does not apply, or that would change a resumed run, is refused only when
    given."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace._given = {*getattr(namespace, "_given", ()), self.dest}
        super().__call__(parser, namespace, values, option_string)


def _real(*, lower=None, upper=None, lower_open=False, positive=False, allow_inf=False):
    """An argparse type: a finite float within bounds (the message names the flag)."""
    if positive:
        lower, lower_open = 0.0, True

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0)):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if lower is not None and (v <= lower if lower_open else v < lower):
            raise argparse.ArgumentTypeError(
                f"must be {'>' if lower_open else '>='} {lower:g}, got {text!r}")
        if upper is not None and v > upper:
            raise argparse.ArgumentTypeError(f"must be <= {upper:g}, got {text!r}")
        return v

    return parse


def _count(lower: int):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lower:
            raise argparse.ArgumentTypeError(f"must be >= {lower}, got {text!r}")
        return v

    return parse


def _lam(text):
    if str(text).strip().lower() in ("inf", "infinity"):
        return "inf"
    return _real(positive=True)(text)


OUTPUT_FILES = ("arguments.json", "checkpoint.npz", "history.csv", "snapshots.npz",
                "summary.json")
LOCK = ".jaxvisco.lock"


def _probe(folder: Path, flag: str, shown: Path) -> None:
    """Make ``folder`` (and its parents) and write a scratch file there, or refuse."""
    for parent in (folder, *folder.parents):
        if parent.exists():
            if not parent.is_dir():
                raise CLIError(f"{flag} {shown}: {parent} is a file, not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".jaxvisco-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise CLIError(f"{flag} {shown}: cannot write in {folder} ({e.strerror})") from None


def _check_target(path: Path, flag: str) -> None:
    """Refuse a file target that cannot be written, before any computing: a folder in its
    place, a parent that is a file, or no permission to write."""
    if path.is_dir():
        raise CLIError(f"{flag} {path}: is a folder, not a file")
    _probe(path.parent, flag, path)


def _check_out(out: Path, *, overwrite: bool, resume: bool = False) -> None:
    """Refuse an output folder that cannot be written or that already holds results."""
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: is a file, not a folder")
    fresh = not out.exists()
    _probe(out, "--resume" if resume else "--out", out)
    if resume or overwrite or fresh:
        return
    used = [p.name for p in out.iterdir() if p.name != LOCK]
    if used:
        raise CLIError(f"--out {out} already holds results ({', '.join(sorted(used)[:4])}"
                       f"{', ...' if len(used) > 4 else ''}): choose another folder, "
                       f"continue it with --resume {out}, or replace it with --overwrite")


class _Lock:
    """An exclusive lock file in the output folder: two runs never write one folder."""

    def __init__(self, out: Path):
        self.path = out / LOCK
        out.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and _alive(pid):
                    raise CLIError(f"--out {out}: another jaxvisco run (pid {pid}) is writing "
                                   f"there") from None
                self.path.unlink(missing_ok=True)  # stale: that run is gone
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(str(os.getpid()))
            return
        raise CLIError(f"--out {out}: cannot take the lock {self.path}")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _write_json(path: Path, data) -> None:
    from ._threadrun import _write_atomic

    text = json.dumps(data, indent=2, allow_nan=False)
    _write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def _assignments(text: str | None, what: str) -> dict:
    out = {}
    if not text:
        return out
    for item in text.split(","):
        if "=" not in item:
            raise CLIError(f"{what}: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise CLIError(f"{what}: {k.strip()} has a non-numeric value {v!r}") from None
    return out


# units a rheometer export may name, as factors to SI (a frequency in Hz becomes an angular
# frequency: omega = 2 pi f)
UNITS = {"": 1.0, "-": 1.0, "1": 1.0, "s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0,
         "pa": 1.0, "kpa": 1e3, "mpa": 1e6, "gpa": 1e9,
         "1/s": 1.0, "s-1": 1.0, "s^-1": 1.0, "rad/s": 1.0, "hz": 2 * math.pi,
         "pa.s": 1.0, "pa s": 1.0, "pa·s": 1.0, "mpa.s": 1e-3, "mpa s": 1e-3, "mpa·s": 1e-3,
         "m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "n/m": 1.0, "mn/m": 1e-3}


def read_csv(path: Path, protocol: str) -> tuple[np.ndarray, dict]:
    """Read a data file: a header row, an optional units row, then numbers; first column
    ``t``/``rate``/``omega``.

    Comma-, semicolon- or tab-separated (taken from the header line); with semicolons or tabs
    a decimal comma is read as a point. A units row (``s``, ``Pa``, ``1/s``, ``Hz``, ``mPa.s``,
    ... see ``UNITS``; empty for none) converts every column to SI. Lines starting with ``#``
    are comments; a UTF-8 byte-order mark and trailing separators are ignored."""
    from ._fit import PROTOCOLS

    xname, _, _, observables = PROTOCOLS[protocol]
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise CLIError(f"cannot read {path}: {e.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (spreadsheet exports) is dropped
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise CLIError(f"{path}, line {line}: not UTF-8 text (byte {raw[e.start]:#x}); save "
                       f"the file as UTF-8") from None
    lines = text.splitlines()
    lines = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise CLIError(f"{path}: the file is empty")
    first = lines[0][1]
    sep = "\t" if "\t" in first else ";" if ";" in first else ","

    def cells_of(ln):  # a trailing separator (spreadsheet exports) adds no column
        cells = [c.strip() for c in ln.split(sep)]
        while len(cells) > 1 and cells[-1] == "":
            cells.pop()
        return cells

    def number(c):
        return float(c.replace(",", ".") if sep != "," else c)

    header = cells_of(first)
    if header[0] != xname:
        raise CLIError(f"{path}: the first column must be {xname!r} for protocol {protocol!r}, "
                       f"found {header[0]!r}")
    if len(header) < 2:
        raise CLIError(f"{path}: no observable columns after {xname!r}")
    for h in header[1:]:
        base = h[:-4] if h.endswith("_err") else h
        if base not in observables:
            raise CLIError(f"{path}: column {h!r} is not an observable of {protocol!r} "
                           f"(expected any of {', '.join(observables)}, or NAME_err for "
                           f"its standard deviations)")
        if h.endswith("_err") and base not in header:
            raise CLIError(f"{path}: column {h!r} has no column {base!r} to go with")
    if len(set(header)) != len(header):
        raise CLIError(f"{path}: a column name appears twice")
    body = lines[1:]
    factors = [1.0] * len(header)
    if body:
        lineno, ln = body[0]
        cells = cells_of(ln)
        try:
            [number(c) for c in cells]
            units = None
        except ValueError:  # not numbers: a units row
            units = [c.strip("[]() ").lower() for c in cells] + [""] * (len(header) - len(cells))
        if units is not None:
            for h, u in zip(header, units):
                if u not in UNITS:
                    raise CLIError(f"{path}, line {lineno}: unknown unit {u!r} of column {h!r} "
                                   f"(known: s, ms, min, Pa, kPa, MPa, 1/s, rad/s, Hz, Pa.s, "
                                   f"mPa.s, m, mm, um, N/m)")
            factors = [UNITS[u] for u in units[:len(header)]]
            body = body[1:]
    rows = []
    for lineno, ln in body:
        cells = cells_of(ln)
        if len(cells) != len(header):
            raise CLIError(f"{path}, line {lineno}: expected {len(header)} values, "
                           f"found {len(cells)}")
        try:
            row = [number(c) * f for c, f in zip(cells, factors)]
        except ValueError:
            raise CLIError(f"{path}, line {lineno}: a value is not a number: {ln!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise CLIError(f"{path}, line {lineno}: non-finite value")
        rows.append(row)
    if len(rows) < 2:
        raise CLIError(f"{path}: need at least two data rows")
    data = np.array(rows)
    return data[:, 0], {h: data[:, j] for j, h in enumerate(header) if j > 0}


def split_errors(columns: dict) -> tuple[dict, dict | None]:
    """``{name: values}`` and ``{name: standard deviations}`` from the ``NAME_err`` columns."""
    data = {k: v for k, v in columns.items() if not k.endswith("_err")}
    sigma = {k[:-4]: v for k, v in columns.items() if k.endswith("_err")}
    return data, sigma or None


def _build_model(name, values):
    import jaxvisco

    cls_name, fields = MODELS[name]
    return getattr(jaxvisco, cls_name)(**{f: values[f] for f in fields})


PROTOCOL_OPTIONS = {"startup-shear": ("rate",), "startup-extension": ("rate",),
                    "step-strain": ("strain",), "caber": ("gamma", "R0")}


def _experiment(path: Path, protocol: str, options: dict, where: str):
    """One experiment from a data file, its protocol and its conditions."""
    import jaxvisco

    from ._fit import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise CLIError(f"{where}: unknown protocol {protocol!r}; choose from "
                       f"{', '.join(PROTOCOLS)}")
    allowed = PROTOCOL_OPTIONS.get(protocol, ())
    for k in options:
        if k not in allowed:
            raise CLIError(f"{where}: {k} does not apply to protocol {protocol}"
                           + (f" (it takes {', '.join(allowed)})" if allowed else ""))
    for k in PROTOCOL_OPTIONS.get(protocol, ()):
        if k in ("rate", "strain"):
            if k not in options:
                raise CLIError(f"{where}: protocol {protocol} needs {k}")
            if options[k] == 0 or not math.isfinite(options[k]):
                raise CLIError(f"{where}: {k} = {options[k]:g} is no {protocol} test")
        elif k in options and not (math.isfinite(options[k]) and options[k] > 0):
            raise CLIError(f"{where}: {k} must be positive and finite")
    x, columns = read_csv(path, protocol)
    data, sigma = split_errors(columns)
    if not data:
        raise CLIError(f"{path}: no observable columns, only errors")
    try:
        return jaxvisco.Experiment(protocol, x, data, sigma=sigma, **options)
    except ValueError as e:
        raise CLIError(f"{path}: {e}") from None


def _data_spec(spec: str):
    """``PATH:PROTOCOL[:name=value,...]`` -> (path, protocol, options)."""
    parts = spec.split(":")
    if len(parts) < 2 or not parts[0] or not parts[1]:
        raise CLIError(f"--data {spec}: expected PATH:PROTOCOL[:name=value,...]")
    options = _assignments(":".join(parts[2:]), f"--data {spec}") if len(parts) > 2 else {}
    return Path(parts[0]), parts[1], options


def _json_number(v):
    v = float(v)
    return v if math.isfinite(v) else None


def cmd_fit(args) -> int:
    import jaxvisco

    given = getattr(args, "_given", set())
    if args.model not in MODELS:
        raise CLIError(f"unknown model {args.model!r}; choose from {', '.join(MODELS)}")
    fields = MODELS[args.model][1]
    names = [n.strip() for n in args.fit.split(",") if n.strip()]
    if not names:
        raise CLIError("--fit names no parameter (e.g. --fit G,lam)")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise CLIError(f"--fit names {', '.join(twice)} twice")
    for n in names:
        if n not in fields:
            raise CLIError(f"model {args.model} has no parameter {n!r} ({', '.join(fields)})")
    fixed = _assignments(args.fixed, "--fixed")
    init = _assignments(args.init, "--init")
    for n in list(fixed) + list(init):
        if n not in fields:
            raise CLIError(f"model {args.model} has no parameter {n!r} ({', '.join(fields)})")
    if set(fixed) & set(names):
        raise CLIError("a parameter cannot be both fitted and fixed")
    values = {f: DEFAULTS[f] for f in fields}
    for n in names:
        values[n] = init.get(n, FIT_START.get(n, DEFAULTS[n]))
    values.update(fixed)
    if args.model in ("ucm", "lcm"):
        if "eta_s" in names:
            raise CLIError(f"{args.model} has no solvent: fit oldroyd-b/oldroyd-a instead")
        values["eta_s"] = 0.0
    to_stdout = args.json == "-"
    for flag, target in (("--json", None if to_stdout else args.json), ("--plot", args.plot)):
        if target:
            _check_target(Path(target), flag)

    # the data: one file with --protocol and its flags, or repeated --data specs
    if args.datasets and args.data:
        raise CLIError("give the data either as one file with --protocol or as --data "
                       "PATH:PROTOCOL[:...] options, not both")
    if args.datasets:
        for flag in ("protocol", "rate", "strain", "gamma", "R0"):
            if flag in given:
                raise CLIError(f"--{flag} belongs to the single-file form; with --data give "
                               f"the conditions in the spec (PATH:PROTOCOL:rate=1)")
        specs = [_data_spec(s) for s in args.datasets]
    else:
        if not args.data:
            raise CLIError("no data: give a CSV file with --protocol, or --data "
                           "PATH:PROTOCOL[:name=value,...]")
        if not args.protocol:
            raise CLIError("the single-file form needs --protocol")
        allowed = PROTOCOL_OPTIONS.get(args.protocol, ())
        for flag in ("rate", "strain", "gamma", "R0"):
            if flag in given and flag not in allowed:
                raise CLIError(f"--{flag} does not apply to --protocol {args.protocol}")
        options = {}
        for flag in allowed:
            v = getattr(args, flag)
            if v is None:
                raise CLIError(f"protocol {args.protocol} needs --{flag}")
            if v == 0:
                raise CLIError(f"--{flag} 0 is no {args.protocol} test (the stress stays 0)")
            options[flag] = v
        specs = [(Path(args.data), args.protocol, options)]
    exps = [_experiment(path, protocol, options,
                        f"--data {path}:{protocol}" if args.datasets else f"--protocol {protocol}")
            for path, protocol, options in specs]
    if args.absolute_sigma:
        missing = [f"{path}: {n}" for (path, _, _), e in zip(specs, exps) for n in e.data
                   if e.sigma is None or n not in e.sigma]
        if missing:
            raise CLIError("--absolute-sigma needs a NAME_err column for every observable; "
                           f"none for {', '.join(missing)}")
    try:
        model = _build_model(args.model, values)
    except ValueError as e:
        raise CLIError(str(e)) from None

    what = ", ".join(e.protocol for e in exps)
    say = (lambda *a, **k: print(*a, file=sys.stderr, **k)) if to_stdout else print
    say(f"jaxvisco fit: {args.model}, {what}: compiling and fitting ...", flush=True)
    t0 = time.perf_counter()
    res = jaxvisco.fit(model, exps, names, method=args.method, max_steps=args.max_steps,
                       absolute_sigma=args.absolute_sigma)
    wall = time.perf_counter() - t0
    dof = res.n_data - len(names)
    say(f"jaxvisco fit: {args.model}, {what}, {res.n_data} data points, {dof} degrees of "
        f"freedom, {int(res.steps)} steps, {wall:.1f} s: {res.message}")
    say(f"  chi2_red = {float(res.chi2_red):.4g}, AIC = {float(res.aic):.4g}, "
        f"BIC = {float(res.bic):.4g}")
    say(f"  {'parameter':<10} {'value':>14} {'std. error':>12} {'rel.':>8}")
    out = {}
    for n in names:
        v, e = float(res.values[n]), float(res.stderr[n])
        if not res.determined[n]:
            say(f"  {n:<10} {v:>14.6g} {'undetermined':>12}")
            out[n] = {"value": v, "stderr": None, "determined": False}
            continue
        rel = e / abs(v) if v != 0 else float("inf")
        say(f"  {n:<10} {v:>14.6g} {e:>12.3g} {100 * rel:>7.2f}%")
        out[n] = {"value": v, "stderr": e, "determined": True}
    for n, v in fixed.items():
        say(f"  {n:<10} {v:>14.6g} {'(fixed)':>12}")
    corr = np.asarray(res.correlation)
    if len(names) > 1:
        say("  correlation: " + "; ".join(
            f"{names[i]}-{names[j]} {corr[i, j]:+.3f}" for i in range(len(names))
            for j in range(i + 1, len(names)) if np.isfinite(corr[i, j])))
    # the fit's residuals (prediction - data) / scale, split by experiment and observable
    scaled, k = [], 0
    r = np.asarray(res.residuals)
    for e in exps:
        scaled.append({})
        for name, y in e.data.items():
            scaled[-1][name] = r[k:k + y.size]
            k += y.size
    residuals = [{"file": str(path), "protocol": protocol,
                  "residuals": {n: [_json_number(v) for v in x] for n, x in per.items()}}
                 for (path, protocol, _), per in zip(specs, scaled)]
    summary = {
        "model": args.model,
        "experiments": [{"file": str(path), "protocol": protocol, "options": options,
                         "n_data": int(sum(y.size for y in e.data.values())),
                         "errors_given": e.sigma is not None}
                        for (path, protocol, options), e in zip(specs, exps)],
        "parameters": out,
        "fixed": fixed,
        "correlation": {"names": names,
                        "matrix": [[_json_number(v) for v in row] for row in corr]},
        "chi2_red": _json_number(res.chi2_red), "aic": _json_number(res.aic),
        "bic": _json_number(res.bic),
        "cost": float(res.cost),
        "n_data": res.n_data,
        "converged": bool(res.converged),
        "message": res.message,
        "steps": int(res.steps),
        "wall_time_s": wall,
        "residuals": residuals,
    }
    if len(specs) == 1:  # the single-file form's keys, kept for scripts
        summary["protocol"], summary["options"] = specs[0][1], specs[0][2]
    summary["absolute_sigma"] = bool(args.absolute_sigma)
    if to_stdout:
        print(json.dumps(summary, indent=2, allow_nan=False))
    elif args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        _write_json(Path(args.json), summary)
        say(f"  wrote {args.json}")
    plot = args.plot or (str(Path(args.json).with_suffix(".png"))
                         if args.json and not to_stdout else None)
    if plot:
        _plot_fit(res.model, exps, scaled, plot)
        say(f"  wrote {plot}")
    return 0 if bool(res.converged) and all(res.determined.values()) else 3


LOG_PROTOCOLS = ("steady-shear", "steady-extension", "saos")
LABELS = {"sigma_xy": "shear stress sigma_xy", "n1": "N1", "n2": "N2", "eta": "viscosity eta",
          "g_storage": "G'", "g_loss": "G''", "eta_e": "extensional viscosity eta_e",
          "modulus": "relaxation modulus G(t)", "radius": "radius R(t)",
          "t": "time t", "rate": "rate", "omega": "angular frequency omega"}


def _plot_fit(model, exps, residuals, path):
    """One panel per experiment: data as points and the fit as a line of the same colour,
    log axes where the data are log-spaced, and underneath the fit's ``residuals`` (one
    ``{observable: (prediction - data) / scale}`` per experiment; the scale is NAME_err where
    given, else the data's RMS)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ._fit import Experiment, predict

    fig, axes = plt.subplots(2, len(exps), figsize=(5 * len(exps), 5.5), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1]}, sharex="col")
    for e, res, ax, rax in zip(exps, residuals, axes[0], axes[1]):
        x = np.asarray(e.x)
        positive = np.all(x > 0)
        logx = positive and (e.protocol in LOG_PROTOCOLS
                             or (x.size > 2 and x.max() / x.min() > 100))
        fine = np.geomspace(x.min(), x.max(), 200) if logx else np.linspace(x.min(), x.max(),
                                                                             200)
        dense = Experiment(e.protocol, fine, {k: np.zeros_like(fine) for k in e.data},
                           **e.options)
        pred = predict(model, dense)
        for name, y in e.data.items():
            (line,) = ax.plot(fine, np.asarray(pred[name]), label=f"{LABELS[name]} (fit)")
            ax.plot(x, np.asarray(y), "o", ms=4, color=line.get_color(),
                    label=f"{LABELS[name]} (data)")
            rax.plot(x, res[name], "o", ms=3, color=line.get_color())
        if logx:
            ax.set_xscale("log")
        if e.protocol in LOG_PROTOCOLS and all(np.all(np.asarray(y) > 0)
                                               for y in e.data.values()):
            ax.set_yscale("log")
        rax.axhline(0.0, color="0.5", lw=0.8)
        rax.set_xlabel(LABELS[exp_xname(e)])
        given = set(e.sigma or ()) & set(e.data)
        rax.set_ylabel("residual / " + ("error" if given == set(e.data) else
                                         "(error or rms)" if given else "rms"))
        ax.set_ylabel(", ".join(LABELS[n] for n in e.data))
        ax.set_title(f"{e.protocol}" + "".join(f", {k} = {v:g}" for k, v in e.options.items()))
        ax.legend(fontsize=7)
    fig.suptitle(f"{type(model).__name__} fit")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def exp_xname(exp):
    from ._fit import PROTOCOLS

    return PROTOCOLS[exp.protocol][0]


def cmd_rheometry(args) -> int:
    from ._demo import rheometry_demo

    out = Path(args.out)
    _check_out(out, overwrite=args.overwrite)
    rheometry_demo(out)
    return 0


ENERGIES = ("neo-hookean", "mooney-rivlin", "gent", "lower-convected")


def _elastic_material(args):
    """The elastic material of ``--model`` (unit shear modulus; --G sets the modulus)."""
    import jaxvisco

    if args.model == "neo-hookean":
        return jaxvisco.Material(energy=jaxvisco.NeoHookean(1.0))
    if args.model == "mooney-rivlin":
        return jaxvisco.Material(energy=jaxvisco.MooneyRivlin(0.5 - args.C2, args.C2))
    if args.model == "gent":
        return jaxvisco.Material(energy=jaxvisco.Gent(1.0, args.L))
    if args.model == "lower-convected":  # the elastic limit of Oldroyd-A (a = -1)
        return jaxvisco.LCM(1.0, math.inf)
    raise CLIError(f"unknown model {args.model!r}; choose from {', '.join(ENERGIES)}")


def _gtag(G: float) -> str:
    return f"{G:.6g}"


def cmd_equilibrium(args) -> int:
    from ._equilibrium import elastic_equilibrium
    from ._plots import equilibrium_figure

    Gs = args.G or [0.2, 0.1]
    given = getattr(args, "_given", set())
    if args.model not in ENERGIES:
        raise CLIError(f"unknown --model {args.model!r}; choose from {', '.join(ENERGIES)}")
    for flag, model in (("C2", "mooney-rivlin"), ("L", "gent")):
        if flag in given and args.model != model:
            raise CLIError(f"--{flag} does not apply to --model {args.model}")
    if args.model == "mooney-rivlin" and not 0 <= args.C2 < 0.5:
        raise CLIError("--C2 must satisfy 0 <= C2 < 0.5 (C1 = 0.5 - C2 keeps unit modulus)")
    out = Path(args.out)
    _check_out(out, overwrite=args.overwrite)
    try:
        material = _elastic_material(args)
        print(f"jaxvisco equilibrium: {args.model}, eps = {args.eps}, grid {args.neta} x "
              f"{args.nxi}, G = {', '.join(_gtag(g) for g in sorted(Gs, reverse=True))} "
              f"(continuation from G = {args.G_start:g})", flush=True)
        res = elastic_equilibrium(Gs, material=material, eps=args.eps, n_xi=args.nxi,
                                  n_eta=args.neta, G_start=args.G_start,
                                  progress=lambda m: print("  " + m, flush=True))
    except ValueError as e:
        raise CLIError(_as_flags(str(e))) from None
    _check_out(out, overwrite=args.overwrite)  # again: the folder may have changed meanwhile
    out.mkdir(parents=True, exist_ok=True)
    per_g = []
    for st in res.states:
        tag = _gtag(st.G)
        np.savetxt(out / f"shape_G{tag}.csv", np.column_stack([st.z_surface, st.h]),
                   delimiter=",", header="z,h", comments="")
        np.savez(out / f"fields_G{tag}.npz", r=st.r, z=st.z, R=st.R, Z=st.Z, p=st.p,
                 sigma=st.sigma, sigma_elastic=st.sigma_elastic)
        per_g.append({"G": st.G, "h_min": st.h_min, "h_max": st.h_max,
                      "h_neck": float(st.h[0]), "h_bulge": float(st.h[-1]),
                      "volume": st.volume, "volume_reference": st.volume_reference,
                      "volume_surface": st.volume_surface,
                      "elastic_energy": st.elastic_energy, "surface_energy": st.surface_energy,
                      "total_energy": st.total_energy, "newton_iterations": st.iterations,
                      "wall_time_s": st.wall_time})
    summary = {"model": args.model, "eps": args.eps, "n_xi": args.nxi, "n_eta": args.neta,
               "G_start": args.G_start, "status": res.status, "message": res.message,
               "wall_time_s": res.wall_time, "states": per_g,
               "continuation": [{"G": s.G, "converged": s.converged,
                                 "newton_iterations": s.iterations, "wall_time_s": s.wall_time}
                                for s in res.steps]}
    _write_json(out / "summary.json", summary)
    if res.states:
        equilibrium_figure(res, out / "equilibrium.png")
    print(f"  {res.status}: {res.message}; wrote {out}/summary.json, shape_G*.csv, "
          f"fields_G*.npz{', equilibrium.png' if res.states else ''}")
    return 0 if res.status == "completed" else 3


THREAD_MODELS = ("newtonian", "oldroyd-b", "johnson-segalman", "fene-p", "fene-cr", "giesekus")
# the material flags each thread model reads (beyond --Oh)
MODEL_FLAGS = {"newtonian": (), "oldroyd-b": ("G", "lam"),
               "johnson-segalman": ("G", "lam", "a"), "fene-p": ("G", "lam", "L"),
               "fene-cr": ("G", "lam", "L"), "giesekus": ("G", "lam", "alpha")}
FLAG = {"G": "--G", "lam": "--lam", "a": "--a", "L": "--L", "alpha": "--alpha", "Oh": "--Oh",
        "nxi": "--nxi", "neta": "--neta", "eps": "--eps", "dt": "--dt", "t_end": "--t-end",
        "rtol": "--rtol", "dt_max": "--dt-max", "steady_speed": "--steady-speed",
        "steady_window": "--steady-window", "h_break": "--h-break",
        "checkpoint_every": "--checkpoint-every", "checkpoint_steps": "--checkpoint-steps",
        "checkpoint_dt": "--checkpoint-dt", "polymer_field": "--polymer-field",
        "method": "--method", "model": "--model", "max_steps": "--max-steps",
        "energy_rtol": "--energy-rtol", "max_memory": "--max-memory"}
# what a resumed run may change: when it stops and how it saves
RESUME_MAY_CHANGE = ("t_end", "max_steps", "checkpoint_every", "checkpoint_steps",
                     "checkpoint_dt", "max_memory")
# library parameter names in messages -> the flag the user typed
LIBRARY_NAMES = (("eta_s", "--Oh"), ("n_xi", "--nxi"), ("n_eta", "--neta"), ("eps", "--eps"))


def _as_flags(message: str) -> str:
    import re

    for name, flag in LIBRARY_NAMES:  # the subject of the message and its bounds only
        message = re.sub(rf"^{name}(?!\w)", flag, message)
        message = re.sub(rf"(?<=[<=] ){name}(?= [<=])", flag, message)
    return message


def _thread_material(args):
    import jaxvisco

    given = getattr(args, "_given", set())
    extra = [FLAG[k] for k in ("G", "lam", "a", "L", "alpha")
             if k in given and k not in MODEL_FLAGS[args.model]]
    if extra:
        raise CLIError(f"{', '.join(extra)} {'does' if len(extra) == 1 else 'do'} not apply to "
                       f"--model {args.model}")
    lam = math.inf if args.lam == "inf" else float(args.lam)
    if args.model == "newtonian":
        return jaxvisco.Newtonian(args.Oh)
    if args.model == "oldroyd-b":
        return jaxvisco.OldroydB(args.G, lam, args.Oh)
    if args.model == "johnson-segalman":
        return jaxvisco.JohnsonSegalman(args.G, lam, args.a, args.Oh)
    if args.model == "fene-p":
        return jaxvisco.FENEP(args.G, lam, args.L, args.Oh)
    if args.model == "fene-cr":
        return jaxvisco.FENECR(args.G, lam, args.L, args.Oh)
    return jaxvisco.Giesekus(args.G, lam, args.alpha, args.Oh)


def _memory_estimate(block: int, n_xi: int) -> float:
    """Bytes a thread run needs at ``n_xi`` columns of ``block`` unknowns: the banded
    Jacobian and its factors (a band of 5 blocks of ``block^2`` per column, FD4), the
    colour tangents of its assembly and their copies through the chord loop, about 10 such
    band arrays, plus 1 GB of runtime and compiled code. Both constants are measured: peak
    resident memory 1.15 / 1.80 GB (method I) and 1.20 / 1.86 GB (method II) at 11 x 201 /
    11 x 801 is 1.07 MB per column = 9.2 band arrays, on 0.94 GB."""
    return 10 * 5 * n_xi * block**2 * 8 + 1.0e9


def _physical_memory() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return math.inf


def _resume_arguments(args) -> dict:
    """The saved run's arguments with the allowed changes of this launch; refuse the rest."""
    out = Path(args.resume)
    saved_path = out / "arguments.json"
    if not (out / "checkpoint.npz").is_file() or not saved_path.is_file():
        raise CLIError(f"--resume {out}: no checkpoint.npz/arguments.json there")
    try:
        saved = json.loads(saved_path.read_text())
        if not isinstance(saved, dict) or "model" not in saved:
            raise ValueError("not a jaxvisco arguments file")
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise CLIError(f"--resume {out}: arguments.json is unreadable ({e})") from None
    given = getattr(args, "_given", set()) - {"resume", "out", "overwrite"}
    changed = [k for k in sorted(given) if k not in RESUME_MAY_CHANGE
               and saved.get(k) != getattr(args, k)]
    if changed:
        raise CLIError("--resume continues the run saved in " + str(out) + ": " + ", ".join(
            f"{FLAG.get(k, '--' + k)} {getattr(args, k)} differs from its {saved.get(k)}"
            for k in changed) + " (only --t-end, --max-steps and the checkpoint options may "
            "change; start a new run in another folder)")
    merged = dict(saved)
    for k in given & set(RESUME_MAY_CHANGE):
        merged[k] = getattr(args, k)
    return merged


def _interrupt_now(signum, frame):
    raise KeyboardInterrupt


def cmd_collapse(args) -> int:
    # until the run's own handlers take over (they stop after a step and save), SIGINT and
    # SIGTERM end the launch cleanly: the lock is released and nothing half-written stays
    old = {sig: signal.signal(sig, _interrupt_now) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _collapse(args)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _collapse(args) -> int:
    from . import _threadrun
    from ._eulerian import Scene, collapse
    from ._mixed import MixedScene, collapse_mixed
    from ._plots import collapse_figures

    resume = bool(args.resume)
    if resume:
        out = Path(args.resume)
        for k, v in _resume_arguments(args).items():
            setattr(args, k, v)
        ck = out / "checkpoint.npz"
        try:
            t_saved = float(_threadrun.read_checkpoint(ck, keys=("t",))["t"])
        except ValueError as e:
            raise CLIError(f"--resume {out}: {e}") from None
        if not args.t_end > t_saved:
            raise CLIError(f"--resume {out}: the run is already at t = {t_saved:.6g}; give a "
                           f"later --t-end to continue it")
    else:
        out = Path(args.out)
    method = args.method
    if method == "mixed" and args.polymer_field != "auto":
        raise CLIError("--polymer-field applies to --method eulerian only (method II carries "
                       "the map)")
    if args.model == "newtonian" and args.polymer_field != "auto":
        raise CLIError("--polymer-field does not apply to --model newtonian (no polymer)")
    if args.dt_max is not None and args.rtol is None:
        raise CLIError("--dt-max applies to adaptive steps: give --rtol as well")
    try:
        material = _thread_material(args)
        if method == "mixed":  # its own checks (lam = inf, a = +-1)
            scene = MixedScene(material, n_xi=args.nxi, n_eta=args.neta, eps=args.eps)
        else:
            scene = Scene(material, n_xi=args.nxi, n_eta=args.neta, eps=args.eps,
                          polymer_field=args.polymer_field)
    except ValueError as e:
        raise CLIError(_as_flags(str(e))) from None
    bound = args.dt if args.rtol is None else args.dt_max
    if bound is not None and args.t_end / bound > args.max_steps:
        raise CLIError(f"--t-end {args.t_end:g} needs {math.ceil(args.t_end / bound)} steps of "
                       f"{'--dt' if args.rtol is None else '--dt-max'} {bound:g}, more than "
                       f"--max-steps {args.max_steps}: raise --max-steps or the step")
    need = _memory_estimate(scene.block, args.nxi)
    limit = args.max_memory * 1e9 if args.max_memory else 0.8 * _physical_memory()
    if need > limit:
        raise CLIError(f"grid --neta {args.neta} x --nxi {args.nxi} needs about "
                       f"{need / 1e9:.1f} GB ({scene.block} unknowns per column), more than "
                       f"{'--max-memory' if args.max_memory else '80% of this machine'} "
                       f"({limit / 1e9:.1f} GB)")
    _check_out(out, overwrite=args.overwrite, resume=resume)

    with _Lock(out):
        if args.overwrite and not resume:
            for name in OUTPUT_FILES:
                (out / name).unlink(missing_ok=True)
            for png in out.glob("*.png"):
                png.unlink()
        _write_json(out / "arguments.json", {k: v for k, v in vars(args).items()
                                             if k not in ("func", "resume", "out", "overwrite",
                                                          "_given", "command")})
        print(f"jaxvisco collapse ({method}): {args.model}, Oh = {args.Oh}, G = {args.G}, "
              f"lam = {args.lam}, eps = {args.eps}, grid {args.neta} x {args.nxi}, "
              f"dt = {args.dt}, t_end = {args.t_end}{' (resumed)' if resume else ''}; "
              f"compiling ...", flush=True)
        width, last = 30, [-1.0]

        def progress(t, h_min, dt, it, speed):
            frac = min(t / args.t_end, 1.0)
            if frac - last[0] < 0.01 and t < args.t_end:
                return
            last[0] = frac
            bar = "#" * int(width * frac) + "." * (width - int(width * frac))
            print(f"  [{bar}] t = {t:8.3f}  h_min = {h_min:.5f}  dt = {dt:.3g}  "
                  f"Newton {it:2d}  |v| = {speed:.1e}", flush=True)

        kw = dict(eps=args.eps, n_xi=args.nxi, n_eta=args.neta, dt=args.dt,
                  t_end=args.t_end, h_break=args.h_break, rtol=args.rtol,
                  dt_max=args.dt_max, steady_speed=args.steady_speed,
                  steady_window=args.steady_window, energy_rtol=args.energy_rtol,
                  checkpoint=out / "checkpoint.npz", checkpoint_every=args.checkpoint_every,
                  checkpoint_steps=args.checkpoint_steps, checkpoint_dt=args.checkpoint_dt,
                  max_steps=args.max_steps, history_file=out / "history.csv",
                  handle_signals=True, resume=out / "checkpoint.npz" if resume else None,
                  progress=progress)
        try:
            if method == "mixed":
                run = collapse_mixed(material, **kw)
            else:
                run = collapse(material, polymer_field=args.polymer_field, **kw)
        except ValueError as e:
            raise CLIError(_as_flags(str(e))) from None
        H = run.history
        np.savez(out / "snapshots.npz", t=run.snapshot_times, u=run.snapshots)
        paths = collapse_figures(run, material, out)
        summary = {"method": method, "model": args.model,
                   **{k: getattr(args, k) for k in MODEL_FLAGS[args.model]},
                   "Oh": args.Oh, "eps": args.eps, "n_xi": args.nxi, "n_eta": args.neta,
                   "dt": args.dt, "rtol": args.rtol, "t_end": args.t_end,
                   "status": run.status, "reason": run.message,
                   "t_final": float(H["t"][-1]), "h_min_final": float(H["h_min"][-1]),
                   "steps": int(len(H["t"]) - 1), "rejected_steps": run.rejected,
                   "wall_time_s": run.wall_time,
                   "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1),
                   "unknowns_per_column": run.scene.block,
                   "polymer_field": ("map" if method == "mixed" else
                                     "labels" if run.scene.labels else
                                     "conformation" if run.scene.polymer else "none"),
                   "record": run.record}
        _write_json(out / "summary.json", summary)
    if run.status == "interrupted":
        print(f"  {run.message}: saved; continue with jaxvisco collapse --resume {out}",
              file=sys.stderr, flush=True)
        return 130
    print(f"  {run.status}: {run.message}; wrote {out}/history.csv, summary.json, "
          f"snapshots.npz, checkpoint.npz, {', '.join(p.name for p in paths)}")
    return 0 if run.status in ("steady", "breakup", "completed", "singular-map") else 3


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jaxvisco", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    real, positive, count = _real(), _real(positive=True), _count

    def command(name, **kw):
        c = sub.add_parser(name, **kw)
        c.register("action", None, _Store)
        c.register("action", "store", _Store)
        return c

    overwrite = dict(action="store_true", help="replace the results already in --out")

    r = command("rheometry", help="rheometry tour of the named models: table + figure")
    r.add_argument("--out", default="results/rheometry", help="output folder")
    r.add_argument("--overwrite", **overwrite)
    r.set_defaults(func=cmd_rheometry)

    f = command("fit", help="fit material parameters to one or several CSV data files")
    f.add_argument("data", nargs="?",
                   help="CSV: header row; first column t, rate or omega (with --protocol)")
    f.add_argument("--data", dest="datasets", action="append", metavar="PATH:PROTOCOL[:k=v]",
                   help="a data set of a joint fit, with its protocol and conditions, e.g. "
                        "s1.csv:startup-shear:rate=1 (repeat for several); a column "
                        "NAME_err gives per-point standard deviations")
    f.add_argument("--protocol",
                   help="steady-shear, startup-shear, saos, startup-extension, "
                        "steady-extension, step-strain or caber")
    f.add_argument("--model", required=True, help=", ".join(MODELS))
    f.add_argument("--fit", required=True, help="comma-separated parameters to fit")
    f.add_argument("--fixed", help="NAME=VALUE,... parameters held fixed")
    f.add_argument("--init", help="NAME=VALUE,... starting values of fitted parameters")
    f.add_argument("--rate", type=real, help="shear or extension rate of a start-up test")
    f.add_argument("--strain", type=real, help="strain of a step-strain test")
    f.add_argument("--gamma", type=positive, default=1.0, help="surface tension (caber)")
    f.add_argument("--R0", type=positive, default=1.0, help="initial radius (caber)")
    f.add_argument("--method", default="levenberg-marquardt",
                   choices=["levenberg-marquardt", "adam", "lbfgs"])
    f.add_argument("--max-steps", type=count(1), default=200)
    f.add_argument("--absolute-sigma", action="store_true",
                   help="take the NAME_err columns as absolute standard deviations (standard "
                        "errors not rescaled by chi2_red)")
    f.add_argument("--json", help="write the fitted parameters and errors as JSON here "
                                  "('-': to stdout, the report to stderr)")
    f.add_argument("--plot", help="figure of data against fit (default: next to --json)")
    f.set_defaults(func=cmd_fit)

    e = command("equilibrium", help="elastic equilibrium of the capillary thread "
                                    "(continuation in G)")
    e.add_argument("--G", type=positive, action="append",
                   help="modulus mu R0/gamma (repeat for several; default 0.2 and 0.1)")
    e.add_argument("--model", default="neo-hookean", help=", ".join(ENERGIES))
    e.add_argument("--C2", type=real, default=0.1,
                   help="Mooney-Rivlin C2 (C1 = 0.5 - C2: unit small-strain modulus)")
    e.add_argument("--L", type=_real(lower=math.sqrt(3), lower_open=True), default=10.0,
                   help="Gent extensibility (L^2 > 3)")
    e.add_argument("--eps", type=real, default=0.05, help="perturbation amplitude")
    e.add_argument("--nxi", type=count(5), default=301, help="xi points")
    e.add_argument("--neta", type=count(3), default=11, help="Chebyshev eta points")
    e.add_argument("--G-start", type=positive, default=100.0,
                   help="stiff start of continuation")
    e.add_argument("--out", default="results/equilibrium", help="output folder")
    e.add_argument("--overwrite", **overwrite)
    e.set_defaults(func=cmd_equilibrium)

    c = command("collapse", help="dynamics of the capillary thread: Eulerian (method I) "
                                 "or mixed Euler-Lagrange (method II)")
    c.add_argument("--method", default="eulerian", choices=("eulerian", "mixed"),
                   help="eulerian: method I (any model, finite lam); mixed: method II, the "
                        "Lagrangian map (lam = inf or newtonian; works at --Oh 0)")
    c.add_argument("--model", default="oldroyd-b", choices=THREAD_MODELS)
    c.add_argument("--G", type=positive, default=0.0119, help="modulus mu R0/gamma")
    c.add_argument("--Oh", type=_real(lower=0.0), default=0.79,
                   help="solvent Ohnesorge number")
    c.add_argument("--lam", type=_lam, default="inf",
                   help="relaxation time (inf: the elastic limit)")
    c.add_argument("--a", type=_real(lower=-1.0, upper=1.0), default=1.0,
                   help="Johnson-Segalman slip, -1 <= a <= 1")
    c.add_argument("--L", type=_real(lower=math.sqrt(3), lower_open=True), default=10.0,
                   help="FENE extensibility (L^2 > 3)")
    c.add_argument("--alpha", type=_real(lower=0.0, upper=1.0), default=0.2,
                   help="Giesekus mobility")
    c.add_argument("--eps", type=real, default=0.05, help="perturbation amplitude")
    c.add_argument("--nxi", type=count(5), default=201,
                   help="xi points (Fig. 3: 101 under-resolves the thread/drop junction)")
    c.add_argument("--neta", type=count(3), default=9, help="Chebyshev eta points")
    c.add_argument("--dt", type=positive, default=0.1,
                   help="time step (Fig. 3: lam = inf keeps the collapse's dt^2 error; the "
                        "plateau is 2.2e-3 off at dt 0.25, 3.9e-4 at 0.1, 9e-5 at 0.05)")
    c.add_argument("--t-end", type=positive, default=60.0,
                   help="end time (60: the Fig. 3 thread has collapsed onto its plateau)")
    c.add_argument("--max-steps", type=count(1), default=100_000,
                   help="most accepted steps; a run that cannot reach --t-end is refused")
    c.add_argument("--rtol", type=positive, default=None,
                   help="adaptive steps by local error control (then --dt is the first step)")
    c.add_argument("--dt-max", type=positive, default=None, help="largest step with --rtol")
    c.add_argument("--steady-speed", type=positive, default=1e-6,
                   help="status steady once the largest speed stays below this ...")
    c.add_argument("--steady-window", type=_real(lower=0.0), default=1.0,
                   help="... for this long (time units)")
    c.add_argument("--energy-rtol", type=positive, default=1e-3,
                   help="stop as unstable when the free energy rises faster than this "
                        "fraction of E(0) per unit time")
    c.add_argument("--h-break", type=positive, default=0.02, help="breakup threshold on h_min")
    c.add_argument("--checkpoint-every", type=positive, default=30.0,
                   help="seconds of wall time between checkpoints (also at the start, on "
                        "Ctrl-C and at the end)")
    c.add_argument("--checkpoint-steps", type=count(1), default=None,
                   help="also checkpoint every this many steps")
    c.add_argument("--checkpoint-dt", type=positive, default=None,
                   help="also checkpoint every this much simulated time")
    c.add_argument("--max-memory", type=positive, default=None,
                   help="GB the run may use (default: 80%% of this machine)")
    c.add_argument("--polymer-field", default="auto",
                   choices=("auto", "labels", "conformation"),
                   help="lam = inf with a = +-1: advect the reference map (labels, stable at "
                        "rest; the auto choice) or A itself (the paper's method I)")
    c.add_argument("--out", default="results/collapse", help="output folder")
    c.add_argument("--overwrite", **overwrite)
    c.add_argument("--resume", help="continue the run saved in this folder (with a later "
                                    "--t-end, say)")
    c.set_defaults(func=cmd_collapse)
    return p


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a one-line usage error (2)
        return int(e.code or 0)
    try:
        return args.func(args)
    except CLIError as e:
        print(f"jaxvisco {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxvisco {args.command}: interrupted (what was checkpointed stays in the "
              f"output folder)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
