"""``jaxvisco fit``: material parameters from rheometer data files.

The data come as one file with ``--protocol`` and its flags, as repeated ``--data
PATH:PROTOCOL[:name=value,...]`` options, or as a TOML specification (``--spec``) that may
also carry the model, the fitted and fixed parameters and a column mapping per file.
"""

import contextlib
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from ._util import CLIError, _assignments, _check_target, _write_json

# name -> (jaxvisco class, parameters, fixed keyword arguments)
MODELS = {
    "oldroyd-b": ("OldroydB", ("G", "lam", "eta_s"), {}),
    "ucm": ("OldroydB", ("G", "lam", "eta_s"), {}),
    "maxwell": ("OldroydB", ("G", "lam", "eta_s"), {}),
    "oldroyd-a": ("OldroydA", ("G", "lam", "eta_s"), {}),
    "lcm": ("OldroydA", ("G", "lam", "eta_s"), {}),
    "fene-p": ("FENEP", ("G", "lam", "L", "eta_s"), {}),
    "fene-cr": ("FENECR", ("G", "lam", "L", "eta_s"), {}),
    "giesekus": ("Giesekus", ("G", "lam", "alpha", "eta_s"), {}),
    "johnson-segalman": ("JohnsonSegalman", ("G", "lam", "a", "eta_s"), {}),
    "ptt": ("PTT", ("G", "lam", "epsilon", "xi", "eta_s"), {"kind": "exponential"}),
    "ptt-linear": ("PTT", ("G", "lam", "epsilon", "xi", "eta_s"), {"kind": "linear"}),
    "rolie-poly": ("RoliePoly", ("G", "lam", "tau_R", "beta", "delta", "eta_s"), {}),
    "power-law": ("PowerLaw", ("K", "n"), {}),
    "carreau-yasuda": ("CarreauYasuda", ("eta0", "eta_inf", "lam", "a", "n"), {}),
    "cross": ("Cross", ("eta0", "eta_inf", "lam", "m"), {}),
    "bingham": ("Bingham", ("tau_y", "eta_p"), {}),
    "herschel-bulkley": ("HerschelBulkley", ("tau_y", "K", "n"), {}),
}
FLOW_CURVES = ("power-law", "carreau-yasuda", "cross", "bingham", "herschel-bulkley")
NO_SOLVENT = ("ucm", "lcm", "maxwell")
# --modes N: a discrete spectrum of upper-convected modes (Maxwell, or Oldroyd-B with solvent)
MULTI_MODE = ("maxwell", "ucm", "oldroyd-b")
DEFAULTS = {"G": 1.0, "lam": 1.0, "eta_s": 0.0, "L": 10.0, "alpha": 0.3, "a": 0.8,
            "epsilon": 0.1, "xi": 0.0, "tau_R": 0.1, "beta": 0.0, "delta": -0.5}
# a starting value for a fitted parameter whose default sits on its bound
FIT_START = {"eta_s": 0.1, "xi": 0.1}

# units a rheometer export may name, as factors to SI (a frequency in Hz becomes an angular
# frequency: omega = 2 pi f)
UNITS = {"": 1.0, "-": 1.0, "1": 1.0, "s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0,
         "pa": 1.0, "kpa": 1e3, "mpa": 1e6, "gpa": 1e9, "%": 1e-2,
         "1/s": 1.0, "s-1": 1.0, "s^-1": 1.0, "rad/s": 1.0, "hz": 2 * math.pi,
         "pa.s": 1.0, "pa s": 1.0, "pa·s": 1.0, "mpa.s": 1e-3, "mpa s": 1e-3, "mpa·s": 1e-3,
         "1/pa": 1.0, "pa-1": 1.0, "1/kpa": 1e-3,
         "m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "n/m": 1.0, "mn/m": 1e-3}

# column names of common rheometer exports (case-insensitive) -> observables
ALIASES = {
    "time": "t", "step time": "t", "shear rate": "rate", "angular frequency": "omega",
    "storage modulus": "g_storage", "loss modulus": "g_loss", "g'": "g_storage",
    "g''": "g_loss", 'g"': "g_loss", "shear stress": "sigma_xy", "viscosity": "eta",
    "shear viscosity": "eta", "first normal stress difference": "n1",
    "normal stress difference": "n1", "n1": "n1", "n2": "n2", "shear strain": "strain",
    "strain": "strain", "compliance": "compliance", "creep compliance": "compliance",
    "extensional viscosity": "eta_e", "relaxation modulus": "modulus", "radius": "radius",
}


def _name_and_unit(cell: str) -> tuple[str, str | None]:
    """``"Storage modulus (Pa)"`` or ``"Shear rate [1/s]"`` -> name and unit."""
    cell = cell.strip()
    for lo, hi in ("()", "[]"):
        if cell.endswith(hi) and lo in cell:
            i = cell.rindex(lo)
            return cell[:i].strip(), cell[i + 1:-1].strip()
    return cell, None


def read_csv(path, protocol: str, *, columns: dict | None = None) -> tuple[np.ndarray, dict]:
    """Read a data file: a header row, an optional units row, then numbers; first column
    ``t``/``rate``/``omega``. ``path`` ``-`` reads standard input.

    Comma-, semicolon- or tab-separated (taken from the header line); with semicolons or tabs
    a decimal comma is read as a point. Units (``s``, ``Pa``, ``1/s``, ``Hz``, ``mPa.s``, ``%``,
    ... see ``UNITS``) come from a units row or from the header cells (``Shear rate [1/s]``)
    and convert every column to SI. Column names are the observables, the names of common
    exports (``ALIASES``: "Storage modulus", "Shear rate", ...) or renamed by ``columns``
    (``{"their name": "observable"}``). Lines starting with ``#`` are comments; a UTF-8
    byte-order mark and trailing separators are ignored."""
    from ..fitting._fit import PROTOCOLS

    xname, _, _, observables = PROTOCOLS[protocol]
    path = Path(path)
    stdin = str(path) == "-"
    shown = "<stdin>" if stdin else str(path)
    try:
        raw = sys.stdin.buffer.read() if stdin else path.read_bytes()
    except OSError as e:
        raise CLIError(f"cannot read {path}: {e.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (spreadsheet exports) is dropped
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise CLIError(f"{shown}, line {line}: not UTF-8 text (byte {raw[e.start]:#x}); save "
                       f"the file as UTF-8") from None
    lines = text.splitlines()
    lines = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise CLIError(f"{shown}: the file is empty")
    first = lines[0][1]
    sep = "\t" if "\t" in first else ";" if ";" in first else ","

    def cells_of(ln):  # a trailing separator (spreadsheet exports) adds no column
        cells = [c.strip() for c in ln.split(sep)]
        while len(cells) > 1 and cells[-1] == "":
            cells.pop()
        return cells

    def number(c):
        return float(c.replace(",", ".") if sep != "," else c)

    mapping = {k.strip().lower(): v for k, v in (columns or {}).items()}
    header, header_units = [], []
    for cell in cells_of(first):
        name, unit = _name_and_unit(cell)
        key = name.lower()
        if key in mapping:
            name = mapping[key]
        elif cell.lower() in mapping:
            name, unit = mapping[cell.lower()], None
        elif name not in observables and name != xname and key in ALIASES:
            name = ALIASES[key]
        header.append(name)
        header_units.append(unit)
    if header[0] != xname:
        raise CLIError(f"{shown}: the first column must be {xname!r} for protocol "
                       f"{protocol!r}, found {header[0]!r}")
    if len(header) < 2:
        raise CLIError(f"{shown}: no observable columns after {xname!r}")
    for h in header[1:]:
        base = h[:-4] if h.endswith("_err") else h
        if base not in observables:
            raise CLIError(f"{shown}: column {h!r} is not an observable of {protocol!r} "
                           f"(expected any of {', '.join(observables)}, or NAME_err for "
                           f"its standard deviations; rename columns with a spec's "
                           f"columns table)")
        if h.endswith("_err") and base not in header:
            raise CLIError(f"{shown}: column {h!r} has no column {base!r} to go with")
    if len(set(header)) != len(header):
        raise CLIError(f"{shown}: a column name appears twice")
    body = lines[1:]
    units = None
    if body:
        lineno, ln = body[0]
        cells = cells_of(ln)
        try:
            [number(c) for c in cells]
        except ValueError:  # not numbers: a units row
            units = [c.strip("[]() ").lower() for c in cells] + [""] * (len(header) - len(cells))
            body = body[1:]
    if units is None:
        units = [(u or "").lower() for u in header_units]
        lineno = lines[0][0]
    for h, u in zip(header, units):
        if u not in UNITS:
            raise CLIError(f"{shown}, line {lineno}: unknown unit {u!r} of column {h!r} "
                           f"(known: s, ms, min, Pa, kPa, MPa, 1/s, rad/s, Hz, Pa.s, "
                           f"mPa.s, 1/Pa, %, m, mm, um, N/m)")
    factors = [UNITS[u] for u in units[:len(header)]]
    rows = []
    for lineno, ln in body:
        cells = cells_of(ln)
        if len(cells) != len(header):
            raise CLIError(f"{shown}, line {lineno}: expected {len(header)} values, "
                           f"found {len(cells)}")
        try:
            row = [number(c) * f for c, f in zip(cells, factors)]
        except ValueError:
            raise CLIError(f"{shown}, line {lineno}: a value is not a number: {ln!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise CLIError(f"{shown}, line {lineno}: non-finite value")
        rows.append(row)
    if len(rows) < 2:
        raise CLIError(f"{shown}: need at least two data rows")
    data = np.array(rows)
    return data[:, 0], {h: data[:, j] for j, h in enumerate(header) if j > 0}


def split_errors(columns: dict) -> tuple[dict, dict | None]:
    """``{name: values}`` and ``{name: standard deviations}`` from the ``NAME_err`` columns."""
    data = {k: v for k, v in columns.items() if not k.endswith("_err")}
    sigma = {k[:-4]: v for k, v in columns.items() if k.endswith("_err")}
    return data, sigma or None


def _build_model(name, values):
    import jaxvisco

    cls_name, fields, fixed = MODELS[name]
    return getattr(jaxvisco, cls_name)(**{f: values[f] for f in fields}, **fixed)


# options each protocol takes in a --data spec; "temperature" is a label for the report
PROTOCOL_OPTIONS = {"startup-shear": ("rate",), "startup-extension": ("rate",),
                    "step-strain": ("strain",), "caber": ("gamma", "R0"),
                    "creep": ("stress",), "laos": ("strain", "omega"),
                    "thinning": ("fidelity", "eps", "t0", "t_end", "nxi", "neta", "dt", "mesh",
                                 "rho", "gamma", "R0")}
# a thinning data set's conditions as the collapse command names them -> the Experiment's
THINNING_NAMES = {"nxi": "n_xi", "neta": "n_eta", "t-end": "t_end"}
# the thinning scene's parameters that --fit may name beside the material's
SCENE_PARAMETERS = ("t0", "eps")
LABEL_OPTIONS = ("temperature",)


def _experiment(path, protocol: str, options: dict, where: str, columns=None):
    """One experiment from a data file, its protocol and its conditions."""
    import jaxvisco

    from ..fitting._fit import PROTOCOLS

    if protocol not in PROTOCOLS:
        raise CLIError(f"{where}: unknown protocol {protocol!r}; choose from "
                       f"{', '.join(PROTOCOLS)}")
    if protocol == "thinning":
        return _thinning_experiment(path, options, where, columns)
    allowed = PROTOCOL_OPTIONS.get(protocol, ())
    for k in options:
        if k not in allowed and k not in LABEL_OPTIONS:
            raise CLIError(f"{where}: {k} does not apply to protocol {protocol}"
                           + (f" (it takes {', '.join(allowed)})" if allowed else ""))
    required = PROTOCOLS[protocol][2]
    for k in allowed:
        if k in required and k not in options:
            raise CLIError(f"{where}: protocol {protocol} needs {k}")
        if k not in options:
            continue
        v = options[k]
        if k in ("rate", "strain", "stress"):
            if v == 0 or not math.isfinite(v):
                raise CLIError(f"{where}: {k} = {v:g} is no {protocol} test")
        elif not (math.isfinite(v) and v > 0):
            raise CLIError(f"{where}: {k} must be positive and finite")
    x, cols = read_csv(path, protocol, columns=columns)
    data, sigma = split_errors(cols)
    if not data:
        raise CLIError(f"{path}: no observable columns, only errors")
    physical = {k: v for k, v in options.items() if k not in LABEL_OPTIONS}
    try:
        return jaxvisco.Experiment(protocol, x, data, sigma=sigma, **physical)
    except ValueError as e:
        raise CLIError(f"{path}: {e}") from None


def _thinning_experiment(path, options, where, columns=None):
    """A thinning data set: columns t and h_min in the scene's units (R0 and
    sqrt(rho R0^3 / gamma)), or in SI with the conditions rho, gamma and R0 (converted here);
    the scene's conditions as the collapse command names them (nxi, neta, dt, mesh, t-end)
    and fidelity, eps, t0."""
    import jaxvisco

    options = {THINNING_NAMES.get(k, k): v for k, v in options.items()}
    allowed = [THINNING_NAMES.get(k, k) for k in PROTOCOL_OPTIONS["thinning"]]
    for k in options:
        if k not in allowed and k not in LABEL_OPTIONS:
            raise CLIError(f"{where}: {k} does not apply to protocol thinning (it takes "
                           f"{', '.join(PROTOCOL_OPTIONS['thinning'])})")
    si = {k: options.pop(k) for k in ("rho", "gamma", "R0") if k in options}
    if si and len(si) != 3:
        raise CLIError(f"{where}: data in SI need all of rho, gamma and R0 (given: "
                       f"{', '.join(si)})")
    for k, v in si.items():
        if not (math.isfinite(v) and v > 0):
            raise CLIError(f"{where}: {k} must be positive and finite")
    x, cols = read_csv(path, "thinning", columns=columns)
    data, sigma = split_errors(cols)
    if si:
        T = math.sqrt(si["rho"] * si["R0"] ** 3 / si["gamma"])
        x = x / T
        data = {k: v / si["R0"] for k, v in data.items()}
        sigma = None if sigma is None else {k: v / si["R0"] for k, v in sigma.items()}
    physical = {k: v for k, v in options.items() if k not in LABEL_OPTIONS}
    try:
        return jaxvisco.Experiment("thinning", x, data, sigma=sigma, **physical)
    except ValueError as e:
        raise CLIError(f"{path}: {e}") from None


def _data_spec(spec: str):
    """``PATH:PROTOCOL[:name=value,...]`` -> (path, protocol, options); a thinning data set's
    ``fidelity`` (0d, 1d, 2d) and ``mesh`` (fixed, moving, thinning) are words."""
    parts = spec.split(":")
    if len(parts) < 2 or not parts[0] or not parts[1]:
        raise CLIError(f"--data {spec}: expected PATH:PROTOCOL[:name=value,...]")
    text = ":".join(parts[2:]) if len(parts) > 2 else ""
    words = {}
    if parts[1] == "thinning" and text:
        items = []
        for item in text.split(","):
            k, eq, v = item.partition("=")
            if eq and k.strip() in ("fidelity", "mesh"):
                words[k.strip()] = v.strip()
            else:
                items.append(item)
        text = ",".join(items)
    options = {**_assignments(text, f"--data {spec}"), **words}
    return Path(parts[0]), parts[1], options


def _json_number(v):
    v = float(v)
    return v if math.isfinite(v) else None


SPEC_KEYS = {"model": str, "fit": list, "per_experiment": list, "fixed": dict, "init": dict,
             "modes": (int, str),
             "weighting": str, "method": str, "max_steps": int, "absolute_sigma": bool,
             "data": list}
SPEC_DATA_KEYS = ("file", "protocol", "columns", *sorted({k for v in PROTOCOL_OPTIONS.values()
                                                          for k in v}), *LABEL_OPTIONS)


def read_spec(path: Path) -> dict:
    """A fit specification (TOML): ``model``, ``fit`` (names), ``fixed``/``init`` tables,
    ``modes``, ``weighting``, ``method``, ``max_steps``, ``absolute_sigma`` and one
    ``[[data]]`` table per file: ``file`` (relative to the spec), ``protocol``, its conditions
    (``rate = 1.0``, ...), an optional ``temperature`` label and a ``columns`` table that
    renames the file's columns to observables."""
    try:
        spec = tomllib.loads(path.read_text())
    except OSError as e:
        raise CLIError(f"--spec {path}: cannot read it ({e.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise CLIError(f"--spec {path}: not valid TOML ({e})") from None
    for k, v in spec.items():
        if k not in SPEC_KEYS:
            raise CLIError(f"--spec {path}: unknown key {k!r} (known: {', '.join(SPEC_KEYS)})")
        if not isinstance(v, SPEC_KEYS[k]) or (SPEC_KEYS[k] is int and isinstance(v, bool)):
            raise CLIError(f"--spec {path}: {k} has the wrong type ({type(v).__name__})")
    for key, allowed in (("weighting", ("auto", "rms", "relative")),
                         ("method", ("levenberg-marquardt", "adam", "lbfgs"))):
        if key in spec and spec[key] not in allowed:
            raise CLIError(f"--spec {path}: {key} must be one of {', '.join(allowed)}, got "
                           f"{spec[key]!r}")
    for table in ("fixed", "init"):
        for k, v in spec.get(table, {}).items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise CLIError(f"--spec {path}: {table}.{k} must be a number")
    data = []
    for i, d in enumerate(spec.get("data", []), 1):
        where = f"--spec {path}, data {i}"
        if not isinstance(d, dict):
            raise CLIError(f"{where}: expected a table")
        for k in d:
            if k not in SPEC_DATA_KEYS:
                raise CLIError(f"{where}: unknown key {k!r}")
        for k in ("file", "protocol"):
            if not isinstance(d.get(k), str):
                raise CLIError(f"{where}: needs {k} = \"...\"")
        columns = d.get("columns", {})
        if not isinstance(columns, dict) or not all(isinstance(v, str)
                                                    for v in columns.values()):
            raise CLIError(f"{where}: columns must map column names to observable names")
        options = {}
        for k, v in d.items():
            if k in ("file", "protocol", "columns"):
                continue
            if k in ("fidelity", "mesh") and d.get("protocol") == "thinning":
                if not isinstance(v, str):
                    raise CLIError(f"{where}: {k} must be a word (\"{k} = ...\")")
                options[k] = v
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise CLIError(f"{where}: {k} must be a number")
            options[k] = float(v)
        file = Path(d["file"])
        data.append((file if file.is_absolute() else path.parent / file, d["protocol"],
                     options, columns))
    spec["data"] = data
    return spec


def _merge_spec(args, given):
    """Fill the flags not given on the command line from ``--spec``."""
    spec = read_spec(Path(args.spec))
    if args.data or args.datasets:
        raise CLIError("give the data either in --spec or on the command line, not both")
    if not spec["data"]:
        raise CLIError(f"--spec {args.spec}: no [[data]] tables")
    for key in ("model", "modes", "weighting", "method", "max_steps", "absolute_sigma"):
        if key in spec and key not in given:
            setattr(args, key, spec[key] if key != "modes" else str(spec[key]))
    if "fit" in spec and "fit" not in given:
        args.fit = ",".join(str(n) for n in spec["fit"])
    if "per_experiment" in spec and "per_experiment" not in given:
        args.per_experiment = ",".join(str(n) for n in spec["per_experiment"])
    for table in ("fixed", "init"):
        if table in spec and table not in given:
            setattr(args, table, ",".join(f"{k}={v}" for k, v in spec[table].items()))
    return spec["data"]


def _flow_curve_start(model_name, exps, names, values):
    """Starting values for a flow curve read off the data: plateau and minimum viscosity,
    the rate where the viscosity has halved, the high-rate slope, the low-rate stress."""
    rates = np.concatenate([np.abs(np.asarray(e.x)) for e in exps])
    etas = np.concatenate([np.asarray(e.data["eta"]) if "eta" in e.data
                           else np.asarray(e.data["sigma_xy"]) / np.asarray(e.x) for e in exps])
    order = np.argsort(rates)
    rates, etas = rates[order], np.abs(etas[order])
    stress = etas * rates
    k = max(2, rates.size // 4)
    slope = np.polyfit(np.log(rates[-k:]), np.log(etas[-k:]), 1)[0]
    half = np.flatnonzero(etas < 0.5 * etas[0])
    start = {
        "eta0": etas[0], "eta_inf": 0.1 * etas[-1], "a": 2.0, "m": 1.0,
        "lam": 1.0 / rates[half[0]] if half.size else 1.0 / np.sqrt(rates[0] * rates[-1]),
        "n": float(np.clip(slope + 1.0, 0.05, 1.5)),
        "K": float(np.exp(np.interp(0.0, np.log(rates), np.log(stress)))),
        "tau_y": 0.5 * stress[0], "eta_p": etas[-1],
    }
    if model_name in ("power-law", "herschel-bulkley"):
        n = start["n"]
        start["K"] = float(np.exp(np.mean(np.log(stress) - n * np.log(rates))))
    for n in names:
        values[n] = float(start[n])


def cmd_fit(args) -> int:
    from .._compile_cache import cacheable, enable_for_cli

    cache = enable_for_cli(args)  # before anything compiles: JAX sets the cache up once
    given = set(getattr(args, "_given", set()))
    given |= {k for k in ("fit", "fixed", "init") if getattr(args, k) is not None}
    spec_data = _merge_spec(args, given) if args.spec else None
    if not args.model:
        raise CLIError("no model: give --model (or model = \"...\" in --spec)")
    if args.model not in MODELS:
        raise CLIError(f"unknown model {args.model!r}; choose from {', '.join(MODELS)}")
    fields = MODELS[args.model][1]
    modes = args.modes
    if modes is not None:
        if args.model not in MULTI_MODE:
            raise CLIError(f"--modes applies to {', '.join(MULTI_MODE)}, not {args.model}")
        if modes != "auto":
            try:
                modes = int(modes)
            except ValueError:
                raise CLIError(f"--modes: expected a number or auto, got {modes!r}") from None
            if modes < 1:
                raise CLIError("--modes must be >= 1")
    if args.fit is None and modes is None:
        raise CLIError("--fit names the parameters to fit (e.g. --fit G,lam)")
    names = [n.strip() for n in (args.fit or "").split(",") if n.strip()]
    if not names and modes is None:
        raise CLIError("--fit names no parameter (e.g. --fit G,lam)")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise CLIError(f"--fit names {', '.join(twice)} twice")
    per = [n.strip() for n in (args.per_experiment or "").split(",") if n.strip()]
    for n in per:
        if n not in names:
            raise CLIError(f"--per-experiment {n}: name it in --fit as well")
    mode_names = _mode_names(modes)
    for n in names:
        base, at, k = n.partition("@")
        if base in mode_names or (modes == "auto" and _numbered(base)):
            continue  # a mode's parameter (refused below with --modes auto)
        if base in SCENE_PARAMETERS:
            continue  # the thinning scene's (refused by the fit without thinning data)
        if base not in fields:
            raise CLIError(f"model {args.model} has no parameter {base!r} "
                           f"({', '.join(fields)})")
        if at and not (k.isdigit() and int(k) >= 1):
            raise CLIError(f"--fit {n}: expected NAME@k with k = 1, 2, ... (the data set)")
    bases = {n.partition("@")[0] for n in names}
    if {n for n in names if "@" not in n} & {n.partition("@")[0] for n in names if "@" in n}:
        raise CLIError("a parameter is fitted either shared (NAME) or per data set (NAME@k)")
    fixed = _assignments(args.fixed, "--fixed")
    init = _assignments(args.init, "--init")
    numbered = sorted(n for n in {*names, *fixed, *init} if _numbered(n))
    if modes == "auto" and numbered:
        raise CLIError(f"{', '.join(numbered)}: with --modes auto the number of modes is "
                       f"chosen by the fit; name G_k and lam_k with --modes N")
    for n in list(fixed) + list(init):
        if n in SCENE_PARAMETERS:
            raise CLIError(f"{n} is a condition of a thinning data set: give it there "
                           f"(--data FILE:thinning:{n}=...), as its value or the fit's start")
        if n not in fields and n not in mode_names:
            raise CLIError(f"model {args.model} has no parameter {n!r} ({', '.join(fields)}"
                           + (f"; with --modes {modes}: G_1 .. G_{modes}, lam_1 .. "
                              f"lam_{modes}" if mode_names else "") + ")")
    if set(fixed) & bases:
        raise CLIError("a parameter cannot be both fitted and fixed")
    if args.model in NO_SOLVENT:
        if "eta_s" in names or "eta_s" in fixed:
            raise CLIError(f"{args.model} has no solvent: fit oldroyd-b/oldroyd-a instead")
    if modes is not None:
        if per or any("@" in n for n in names):
            raise CLIError("--modes fits one spectrum for all data sets (no NAME@k)")
        extra = set(names) - {"G", "lam", "eta_s", *mode_names}
        if extra or set(fixed) - {"eta_s", *mode_names} or set(init) - set(mode_names):
            raise CLIError(f"with --modes, --fit, --fixed and --init take the modes' "
                           f"parameters (G and lam: all of them; G_k, lam_k: one of them"
                           f"{', k = 1 .. ' + str(modes) if mode_names else ''}) and eta_s "
                           f"(oldroyd-b)")
    to_stdout = args.json == "-"
    for flag, target in (("--json", None if to_stdout else args.json), ("--plot", args.plot)):
        if target:
            _check_target(Path(target), flag)

    # the data: one file with --protocol and its flags, repeated --data specs, or --spec
    if args.datasets and args.data:
        raise CLIError("give the data either as one file with --protocol or as --data "
                       "PATH:PROTOCOL[:...] options, not both")
    single_flags = ("protocol", "rate", "strain", "stress", "omega", "gamma", "R0")
    if spec_data is not None or args.datasets:
        for flag in single_flags:
            if flag in given:
                raise CLIError(f"--{flag} belongs to the single-file form; with --data or "
                               f"--spec give the conditions with each data set")
        specs = spec_data or [(*_data_spec(s), None) for s in args.datasets]
    else:
        if not args.data:
            raise CLIError("no data: give a CSV file with --protocol, --data "
                           "PATH:PROTOCOL[:name=value,...] or --spec FILE.toml")
        if not args.protocol:
            raise CLIError("the single-file form needs --protocol")
        allowed = PROTOCOL_OPTIONS.get(args.protocol, ())
        for flag in single_flags[1:]:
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
        specs = [(Path(args.data), args.protocol, options, None)]
    if sum(str(p) == "-" for p, *_ in specs) > 1:
        raise CLIError("standard input (-) can feed one data set only")
    exps = [_experiment(path, protocol, options,
                        f"--data {path}:{protocol}" if len(specs) > 1 or args.datasets
                        else f"--protocol {protocol}", columns)
            for path, protocol, options, columns in specs]
    if modes is not None and any(e.protocol == "thinning" for e in exps):
        raise CLIError("--modes fits a spectrum to rheometry data; the thread levels of a "
                       "thinning data set take a single-mode material")
    if args.model in FLOW_CURVES:
        other = sorted({e.protocol for e in exps} - {"steady-shear"})
        if other:
            raise CLIError(f"{args.model} is a flow curve: it fits steady-shear data only, "
                           f"not {', '.join(other)}")
    if args.absolute_sigma:
        missing = [f"{path}: {n}" for (path, *_), e in zip(specs, exps) for n in e.data
                   if e.sigma is None or n not in e.sigma]
        if missing:
            raise CLIError("--absolute-sigma needs a NAME_err column for every observable; "
                           f"none for {', '.join(missing)}")

    names = [m for n in names for m in ([f"{n}@{k}" for k in range(1, len(exps) + 1)]
                                        if n in per else [n])]
    for n in names:
        base, at, k = n.partition("@")
        if at and int(k) > len(exps):
            raise CLIError(f"--fit {n}: there are {len(exps)} data sets")
    values = {f: DEFAULTS.get(f, 1.0) for f in fields}
    if args.model in FLOW_CURVES:
        _flow_curve_start(args.model, exps, [n for n in bases if n not in init], values)
    for n in bases - set(SCENE_PARAMETERS):
        if n in init:
            values[n] = init[n]
        elif args.model not in FLOW_CURVES:
            values[n] = FIT_START.get(n, DEFAULTS.get(n, 1.0))
    values.update(fixed)
    if args.model in NO_SOLVENT:
        values["eta_s"] = 0.0
    if modes is None:
        try:
            model = _build_model(args.model, values)
        except ValueError as e:
            raise CLIError(str(e)) from None

    what = ", ".join(e.protocol for e in exps)
    say = (lambda *a, **k: print(*a, file=sys.stderr, **k)) if to_stdout else print
    note = f" (compilation cache {cache})" if cache else ""
    t0 = time.perf_counter()
    try:
        with cacheable(cache) if cache else contextlib.nullcontext():
            res, shown, spectrum, names = _run_fit(args, model if modes is None else None,
                                                   exps, names, modes, fixed, given, what,
                                                   note, say, init=init)
    except ValueError as e:  # a start outside the bounds, too few data for the modes, ...
        raise CLIError(str(e)) from None
    wall = time.perf_counter() - t0
    dof = res.n_data - len(names)
    say(f"jaxvisco fit: {args.model}, {what}, {res.n_data} data points, {dof} degrees of "
        f"freedom, {int(res.steps)} steps, {wall:.1f} s: {res.message}")
    if spectrum is not None:
        say(f"  {spectrum.n_modes} modes, chosen by {spectrum.criterion.upper()}"
            if modes == "auto" else f"  {spectrum.n_modes} modes")
    say(f"  chi2_red = {float(res.chi2_red):.4g}, AIC = {float(res.aic):.4g}, "
        f"BIC = {float(res.bic):.4g}")
    say(f"  {'parameter':<10} {'value':>14} {'std. error':>12} {'rel.':>8}")
    out = {}
    for n in names:
        d = shown[n]
        v, e = float(res.values[n]), float(res.stderr[n])
        if not res.determined[n]:
            say(f"  {d:<10} {v:>14.6g} {'undetermined':>12}")
            out[d] = {"value": v, "stderr": None, "determined": False}
            continue
        rel = e / abs(v) if v != 0 else float("inf")
        poor = n in res.poorly_determined  # determined, but the error exceeds the value
        say(f"  {d:<10} {v:>14.6g} {e:>12.3g} {100 * rel:>7.2f}%"
            + ("  error > value" if poor else ""))
        out[d] = {"value": v, "stderr": e, "determined": True, "error_exceeds_value": poor}
    for n, v in fixed.items():
        say(f"  {n:<10} {v:>14.6g} {'(fixed)':>12}")
    poor = [shown[n] for n in names if n in res.poorly_determined]
    if poor:
        say(f"  warning: the data do not determine {', '.join(poor)} to one significant "
            f"digit (standard error above the value)")
    order = [list(res.names).index(n) for n in names]
    corr = np.asarray(res.correlation)[np.ix_(order, order)]
    labels = [shown[n] for n in names]
    if 1 < len(names) <= 6:
        say("  correlation: " + "; ".join(
            f"{labels[i]}-{labels[j]} {corr[i, j]:+.3f}" for i in range(len(names))
            for j in range(i + 1, len(names)) if np.isfinite(corr[i, j])))
    units = _scene_units(specs)
    if units:
        say(f"  scene units of the thinning data (from rho, gamma, R0): length R0 = "
            f"{units['length_m']:.4g} m, time sqrt(rho R0^3 / gamma) = {units['time_s']:.4g} s, "
            f"stress gamma / R0 = {units['stress_Pa']:.4g} Pa, viscosity sqrt(rho gamma R0) = "
            f"{units['viscosity_Pa_s']:.4g} Pa s: the parameters above are in these units")
    windows = _window_fits(exps)
    for k, w in windows.items():
        say(f"  data set {k + 1} (thinning), the classical window line fit: "
            + (f"lambda_E = {w['lambda_E']:.6g} +- {w['stderr']:.3g} over t in "
               f"[{w['window'][0]:.4g}, {w['window'][1]:.4g}] ({w['points']} points)"
               if "lambda_E" in w else w["error"]))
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
                 for (path, protocol, *_), per in zip(specs, scaled)]
    summary = {
        "model": args.model,
        "experiments": [{"file": str(path), "protocol": protocol, "options": options,
                         "n_data": int(sum(y.size for y in e.data.values())),
                         "errors_given": e.sigma is not None}
                        for (path, protocol, options, _), e in zip(specs, exps)],
        "parameters": out,
        "fixed": fixed,
        "correlation": {"names": labels,
                        "matrix": [[_json_number(v) for v in row] for row in corr]},
        "chi2_red": _json_number(res.chi2_red), "aic": _json_number(res.aic),
        "bic": _json_number(res.bic),
        "cost": float(res.cost),
        "n_data": res.n_data,
        "converged": bool(res.converged),
        "message": res.message,
        "steps": int(res.steps),
        "wall_time_s": wall,
        "weighting": args.weighting if spectrum is None or "weighting" in given else "relative",
        "residuals": residuals,
    }
    if units:
        summary["scene_units"] = units
    if windows:
        summary["window_fits"] = {str(k + 1): w for k, w in windows.items()}
    if spectrum is not None:
        summary["modes"] = spectrum.n_modes
        summary["mode_scores"] = {str(N): s for N, s in spectrum.scores.items()}
        summary["criterion"] = spectrum.criterion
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
        with cacheable(cache) if cache else contextlib.nullcontext():
            _plot_fit(res.models, _fitted_scenes(res, exps), scaled, plot, windows)
        say(f"  wrote {plot}")
    return 0 if bool(res.converged) and all(res.determined.values()) else 3


def _scene_units(specs) -> dict | None:
    """The scene's units of thinning data given in SI (rho, gamma, R0), or None."""
    for _, protocol, options, _ in specs:
        if protocol == "thinning" and "rho" in options:
            rho, gamma, R0 = options["rho"], options["gamma"], options["R0"]
            return {"length_m": R0, "time_s": math.sqrt(rho * R0**3 / gamma),
                    "stress_Pa": gamma / R0, "viscosity_Pa_s": math.sqrt(rho * gamma * R0)}
    return None


def _window_fits(exps) -> dict:
    """The classical analysis of each thinning data set: ``lambda_E`` of the window line fit
    (:func:`jaxvisco.window_fit`), or why there is none."""
    from ..fitting._thinning import window_fit

    out = {}
    for k, e in enumerate(exps):
        if e.protocol != "thinning":
            continue
        try:
            w = window_fit(np.asarray(e.x), np.asarray(e.data["h_min"]))
            out[k] = {"lambda_E": w.lambda_E, "stderr": w.stderr, "slope": w.slope,
                      "window": list(w.window), "points": w.points, "rule": w.rule}
        except ValueError as err:
            out[k] = {"error": f"no window line fit: {err}"}
    return out


def _fitted_scenes(res, exps):
    """The experiments with the fitted scene parameters (t0, eps) of thinning data sets."""
    import jaxvisco

    from ..fitting._fit import experiment_scenes

    theta = [res.values[n] for n in res.names]
    out = []
    for e, scene in zip(exps, experiment_scenes(res.names, theta, exps)):
        if scene:
            e = jaxvisco.Experiment(e.protocol, e.x, dict(e.data), sigma=e.sigma,
                                    **{**e.options, **{k: float(v) for k, v in scene.items()}})
        out.append(e)
    return out


def _numbered(name: str) -> bool:
    """``G_k`` or ``lam_k``: a parameter of one mode of a spectrum."""
    base, _, k = name.partition("_")
    return base in ("G", "lam") and k.isdigit()


def _mode_names(modes) -> tuple:
    """``G_1 .. G_N, lam_1 .. lam_N`` for ``--modes N`` (none for auto or without modes)."""
    if not isinstance(modes, int):
        return ()
    return tuple(f"{p}_{k}" for p in ("G", "lam") for k in range(1, modes + 1))


def _held_modes(names, fixed, modes) -> dict:
    """The modes' parameters held in a spectrum fit: those of ``--fixed``, and, when
    ``--fit`` names single modes' parameters, every mode parameter it does not name (held at
    its start, or its --init value); ``G``/``lam`` in ``--fit`` name all moduli/times."""
    held = {n: v for n, v in fixed.items() if n != "eta_s"}
    listed = {n for n in names if n != "eta_s"}
    if listed - {"G", "lam"}:
        fitted = {m for n in listed for m in (
            [f"{n}_{k}" for k in range(1, modes + 1)] if n in ("G", "lam") else [n])}
        held.update({n: None for n in _mode_names(modes) if n not in fitted and n not in held})
    return held


def _run_fit(args, model, exps, names, modes, fixed, given, what, note, say, init=None):
    """The fit itself (one material, or a spectrum of ``modes``): the result, display names,
    the spectrum (or None) and the fitted names in display order."""
    import jaxvisco

    if modes is None:
        say(f"jaxvisco fit: {args.model}, {what}: compiling and fitting{note} ...", flush=True)
        res = jaxvisco.fit(model, exps, names, method=args.method, max_steps=args.max_steps,
                           absolute_sigma=args.absolute_sigma, weighting=args.weighting)
        shown = {n: n for n in names}
        spectrum = None
    else:
        say(f"jaxvisco fit: {args.model}, {what}: fitting a spectrum of {modes} modes"
            f"{note} ...", flush=True)
        solvent = args.model == "oldroyd-b"
        eta_s = None if solvent and "eta_s" not in fixed else fixed.get("eta_s", 0.0)

        def progress(N, score):
            say(f"  {N} modes: chi2_red {score['chi2_red']:.4g}, AIC {score['aic']:.5g}, "
                f"BIC {score['bic']:.5g}"
                + ("" if score["converged"] and score["determined"] else
                   " (not converged)" if not score["converged"] else " (undetermined)"),
                flush=True)

        spectrum = jaxvisco.fit_spectrum(
            exps, modes, eta_s=eta_s, criterion=args.criterion, method=args.method,
            max_steps=max(args.max_steps, 400), absolute_sigma=args.absolute_sigma,
            weighting="relative" if "weighting" not in given else args.weighting,
            callback=progress, fixed=_held_modes(names, fixed, modes) or None,
            init={n: v for n, v in (init or {}).items()} or None)
        res = spectrum.result
        lam = [float(res.model.modes[k].lam) for k in range(spectrum.n_modes)]
        rank = {k: r for r, k in enumerate(np.argsort(lam))}
        shown = {}
        for k in range(spectrum.n_modes):
            for p in ("G", "lam"):
                if f"modes.{k}.{p}" in res.values:  # held ones are not fitted
                    shown[f"modes.{k}.{p}"] = f"{p}_{rank[k] + 1}"
        if eta_s is None:
            shown["eta_s"] = "eta_s"
        shown = dict(sorted(shown.items(), key=lambda kv: _display_key(kv[1])))
        names = list(shown)
    return res, shown, spectrum, names


def _display_key(name):
    base, _, k = name.partition("_")
    return (int(k) if k.isdigit() else 10**6, base)


LOG_PROTOCOLS = ("steady-shear", "steady-extension", "saos")
LABELS = {"sigma_xy": "shear stress sigma_xy [Pa]", "n1": "N1 [Pa]", "n2": "N2 [Pa]",
          "eta": "viscosity eta [Pa s]", "g_storage": "G' [Pa]", "g_loss": "G'' [Pa]",
          "eta_e": "extensional viscosity eta_e [Pa s]", "modulus": "relaxation modulus G(t) "
          "[Pa]", "radius": "radius R(t) [m]", "h_min": "minimum radius h_min / R0",
          "strain": "shear strain", "compliance":
          "creep compliance J(t) [1/Pa]", "t": "time t [s]", "rate": "rate [1/s]",
          "omega": "angular frequency omega [rad/s]"}


def _predict_all(models, exps):
    import equinox as eqx

    from ..fitting._fit import predict

    return eqx.filter_jit(lambda ms, es: [predict(m, e) for m, e in zip(ms, es)])(models, exps)


def _plot_fit(models, exps, residuals, path, windows=None):
    """One panel per experiment (``models[i]``: the fitted material of experiment ``i``):
    data as points and the fit as a line of the same colour, log axes where the data are
    log-spaced (and for the radius of a thinning thread), the classical window line fit of a
    thinning data set dashed (``windows``), and underneath the fit's ``residuals`` (one
    ``{observable: (prediction - data) / scale}`` per experiment; the scale is NAME_err
    where given, else the data's RMS)"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .. import _compile_cache
    from ..fitting._fit import PROTOCOLS, Experiment

    dense, logs = [], []
    for e in exps:
        x = np.asarray(e.x)
        logx = bool(np.all(x > 0)) and e.protocol != "thinning" and (
            e.protocol in LOG_PROTOCOLS or (x.size > 2 and x.max() / x.min() > 100))
        fine = np.geomspace(x.min(), x.max(), 200) if logx else np.linspace(x.min(), x.max(),
                                                                             200)
        dense.append(Experiment(e.protocol, fine, {k: np.ones_like(fine) for k in e.data},
                                **e.options))
        logs.append(logx)
    preds = _compile_cache.call(_predict_all, list(models), dense)
    fig, axes = plt.subplots(2, len(exps), figsize=(5 * len(exps), 5.5), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1]}, sharex="col")
    for e, d, pred, logx, res, ax, rax in zip(exps, dense, preds, logs, residuals, axes[0],
                                              axes[1]):
        x, fine = np.asarray(e.x), np.asarray(d.x)
        for name, y in e.data.items():
            (line,) = ax.plot(fine, np.asarray(pred[name]), label=f"{LABELS[name]} (fit)")
            ax.plot(x, np.asarray(y), "o", ms=4, color=line.get_color(),
                    label=f"{LABELS[name]} (data)")
            rax.plot(x, res[name], "o", ms=3, color=line.get_color())
        if logx:
            ax.set_xscale("log")
        if e.protocol in LOG_PROTOCOLS + ("thinning",) and all(np.all(np.asarray(y) > 0)
                                                               for y in e.data.values()):
            ax.set_yscale("log")
        w = (windows or {}).get(exps.index(e), {})
        if "lambda_E" in w:
            y = np.log(np.asarray(e.data["h_min"]))
            tw = np.linspace(*w["window"], 50)
            sel = (x >= w["window"][0]) & (x <= w["window"][1])
            c = np.mean(y[sel] - w["slope"] * x[sel])
            ax.plot(tw, np.exp(c + w["slope"] * tw), "k--", lw=1,
                    label=f"window line fit, lambda_E = {w['lambda_E']:.4g}")
        rax.axhline(0.0, color="0.5", lw=0.8)
        rax.set_xlabel("time t / sqrt(rho R0^3 / gamma)" if e.protocol == "thinning"
                       else LABELS[PROTOCOLS[e.protocol][0]])
        given = set(e.sigma or ()) & set(e.data)
        rax.set_ylabel("residual / " + ("error" if given == set(e.data) else
                                         "(error or rms)" if given else "rms"))
        ax.set_ylabel(", ".join(LABELS[n] for n in e.data))
        ax.set_title(f"{e.protocol}" + "".join(
            f", {k} = {v:g}" if isinstance(v, float) else f", {k} = {v}"
            for k, v in e.options.items() if k != "t_end"))
        ax.legend(fontsize=7)
    fig.suptitle(f"{type(models[0]).__name__} fit")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
