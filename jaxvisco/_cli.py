"""The ``jaxvisco`` command line: ``jaxvisco rheometry`` (demo), ``jaxvisco fit``,
``jaxvisco equilibrium`` (the elastic thread) and ``jaxvisco collapse`` (its dynamics, method I
or II)."""

import argparse
import json
import math
import sys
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


def read_csv(path: Path, protocol: str) -> tuple[np.ndarray, dict]:
    """Read a data file: a header row, then numbers; first column ``t``/``rate``/``omega``."""
    from ._fit import PROTOCOLS

    xname, _, _, observables = PROTOCOLS[protocol]
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise CLIError(f"cannot read {path}: {e.strerror}") from None
    lines = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise CLIError(f"{path}: the file is empty")
    header = [h.strip() for h in lines[0][1].split(",")]
    if header[0] != xname:
        raise CLIError(f"{path}: the first column must be {xname!r} for protocol {protocol!r}, "
                       f"found {header[0]!r}")
    if len(header) < 2:
        raise CLIError(f"{path}: no observable columns after {xname!r}")
    for h in header[1:]:
        if h not in observables:
            raise CLIError(f"{path}: column {h!r} is not an observable of {protocol!r} "
                           f"(expected any of {', '.join(observables)})")
    if len(set(header)) != len(header):
        raise CLIError(f"{path}: a column name appears twice")
    rows = []
    for lineno, ln in lines[1:]:
        cells = [c.strip() for c in ln.split(",")]
        if len(cells) != len(header):
            raise CLIError(f"{path}, line {lineno}: expected {len(header)} values, "
                           f"found {len(cells)}")
        try:
            row = [float(c) for c in cells]
        except ValueError:
            raise CLIError(f"{path}, line {lineno}: a value is not a number: {ln!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise CLIError(f"{path}, line {lineno}: non-finite value")
        rows.append(row)
    if len(rows) < 2:
        raise CLIError(f"{path}: need at least two data rows")
    data = np.array(rows)
    return data[:, 0], {h: data[:, j] for j, h in enumerate(header) if j > 0}


def _build_model(name, values):
    import jaxvisco

    cls_name, fields = MODELS[name]
    return getattr(jaxvisco, cls_name)(**{f: values[f] for f in fields})


def cmd_fit(args) -> int:
    import jaxvisco

    from ._fit import PROTOCOLS

    if args.protocol not in PROTOCOLS:
        raise CLIError(f"unknown protocol {args.protocol!r}; choose from {', '.join(PROTOCOLS)}")
    if args.model not in MODELS:
        raise CLIError(f"unknown model {args.model!r}; choose from {', '.join(MODELS)}")
    fields = MODELS[args.model][1]
    names = [n.strip() for n in args.fit.split(",") if n.strip()]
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

    x, data = read_csv(Path(args.data), args.protocol)
    options = {}
    if args.protocol in ("startup-shear", "startup-extension"):
        if args.rate is None:
            raise CLIError(f"protocol {args.protocol} needs --rate")
        options["rate"] = args.rate
    if args.protocol == "step-strain":
        if args.strain is None:
            raise CLIError("protocol step-strain needs --strain")
        options["strain"] = args.strain
    if args.protocol == "caber":
        options.update(gamma=args.gamma, R0=args.R0)
    try:
        model = _build_model(args.model, values)
        exp = jaxvisco.Experiment(args.protocol, x, data, **options)
    except ValueError as e:
        raise CLIError(str(e)) from None

    t0 = time.perf_counter()
    res = jaxvisco.fit(model, exp, names, method=args.method, max_steps=args.max_steps)
    wall = time.perf_counter() - t0
    dof = res.n_data - len(names)
    print(f"jaxvisco fit: {args.model}, {args.protocol}, {res.n_data} data points, "
          f"{dof} degrees of freedom, {int(res.steps)} steps, {wall:.1f} s: {res.message}")
    print(f"  {'parameter':<10} {'value':>14} {'std. error':>12} {'rel.':>8}")
    out = {}
    for n in names:
        v, e = float(res.values[n]), float(res.stderr[n])
        rel = e / abs(v) if v != 0 else float("inf")
        print(f"  {n:<10} {v:>14.6g} {e:>12.3g} {100 * rel:>7.2f}%")
        out[n] = {"value": v, "stderr": e}
    for n, v in fixed.items():
        print(f"  {n:<10} {v:>14.6g} {'(fixed)':>12}")
    summary = {
        "model": args.model,
        "protocol": args.protocol,
        "options": options,
        "parameters": out,
        "fixed": fixed,
        "cost": float(res.cost),
        "n_data": res.n_data,
        "converged": bool(res.converged),
        "message": res.message,
        "steps": int(res.steps),
        "wall_time_s": wall,
    }
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2))
        print(f"  wrote {args.json}")
    plot = args.plot or (str(Path(args.json).with_suffix(".png")) if args.json else None)
    if plot:
        _plot_fit(res.model, exp, plot)
        print(f"  wrote {plot}")
    return 0 if bool(res.converged) else 3


def _plot_fit(model, exp, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ._fit import Experiment, predict

    x = np.asarray(exp.x)
    if exp.protocol in ("steady-shear", "steady-extension", "saos"):
        fine = np.geomspace(x.min(), x.max(), 100)
    else:
        fine = np.linspace(x.min(), x.max(), 200)
    dense = Experiment(exp.protocol, fine, {k: np.zeros_like(fine) for k in exp.data},
                       **exp.options)
    pred = predict(model, dense)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, y in exp.data.items():
        (line,) = ax.plot(fine, np.asarray(pred[name]), label=f"{name} (fit)")
        ax.plot(x, np.asarray(y), "o", ms=4, color=line.get_color(), label=f"{name} (data)")
    if exp.protocol in ("steady-shear", "steady-extension", "saos"):
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel({"t": "t", "rate": "rate", "omega": "omega"}[exp_xname(exp)])
    ax.legend()
    ax.set_title(f"{type(model).__name__}: {exp.protocol}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def exp_xname(exp):
    from ._fit import PROTOCOLS

    return PROTOCOLS[exp.protocol][0]


def cmd_rheometry(args) -> int:
    from ._demo import rheometry_demo

    rheometry_demo(Path(args.out))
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
    if args.model == "mooney-rivlin" and not 0 <= args.C2 < 0.5:
        raise CLIError("--C2 must satisfy 0 <= C2 < 0.5 (C1 = 0.5 - C2 keeps unit modulus)")
    out = Path(args.out)
    try:
        material = _elastic_material(args)
        print(f"jaxvisco equilibrium: {args.model}, eps = {args.eps}, grid {args.neta} x "
              f"{args.nxi}, G = {', '.join(_gtag(g) for g in sorted(Gs, reverse=True))} "
              f"(continuation from G = {args.G_start:g})", flush=True)
        res = elastic_equilibrium(Gs, material=material, eps=args.eps, n_xi=args.nxi,
                                  n_eta=args.neta, G_start=args.G_start,
                                  progress=lambda m: print("  " + m, flush=True))
    except ValueError as e:
        raise CLIError(str(e)) from None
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
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if res.states:
        equilibrium_figure(res, out / "equilibrium.png")
    print(f"  {res.status}: {res.message}; wrote {out}/summary.json, shape_G*.csv, "
          f"fields_G*.npz{', equilibrium.png' if res.states else ''}")
    return 0 if res.status == "completed" else 3


THREAD_MODELS = ("newtonian", "oldroyd-b", "johnson-segalman", "fene-p", "fene-cr", "giesekus")


def _thread_material(args):
    import jaxvisco

    lam = math.inf if str(args.lam).lower() in ("inf", "infinity") else float(args.lam)
    if args.model == "newtonian":
        return jaxvisco.Newtonian(args.Oh)
    if args.G is None or args.G <= 0:
        raise CLIError(f"--model {args.model} needs --G > 0 (G = 0 is --model newtonian)")
    if args.model == "oldroyd-b":
        return jaxvisco.OldroydB(args.G, lam, args.Oh)
    if args.model == "johnson-segalman":
        return jaxvisco.JohnsonSegalman(args.G, lam, args.a, args.Oh)
    if args.model == "fene-p":
        return jaxvisco.FENEP(args.G, lam, args.L, args.Oh)
    if args.model == "fene-cr":
        return jaxvisco.FENECR(args.G, lam, args.L, args.Oh)
    if args.model == "giesekus":
        return jaxvisco.Giesekus(args.G, lam, args.alpha, args.Oh)
    raise CLIError(f"unknown model {args.model!r}; choose from {', '.join(THREAD_MODELS)}")


def cmd_collapse(args) -> int:
    from ._eulerian import collapse
    from ._mixed import MixedScene, collapse_mixed
    from ._plots import collapse_figures

    out = Path(args.out)
    resume = None
    if args.resume:
        out = Path(args.resume)
        saved = out / "arguments.json"
        if not (out / "checkpoint.npz").exists() or not saved.exists():
            raise CLIError(f"--resume {out}: no checkpoint.npz/arguments.json there")
        keep = json.loads(saved.read_text())
        for k, v in keep.items():
            if k not in ("resume", "out", "func"):
                setattr(args, k, v)
        resume = out / "checkpoint.npz"
    try:
        material = _thread_material(args)
        if not math.isfinite(args.t_end) or args.t_end <= 0:
            raise CLIError("--t-end must be positive")
        method = args.method
        if method == "mixed" and args.polymer_field != "auto":
            raise CLIError("--polymer-field applies to --method eulerian only (method II "
                           "carries the map)")
        if method == "mixed":  # its own checks (lam = inf, a = +-1) before any output
            MixedScene(material, n_xi=args.nxi, n_eta=args.neta, eps=args.eps)
    except ValueError as e:
        raise CLIError(str(e)) from None
    out.mkdir(parents=True, exist_ok=True)
    (out / "arguments.json").write_text(json.dumps(
        {k: v for k, v in vars(args).items() if k not in ("func", "resume", "out")}, indent=2))
    print(f"jaxvisco collapse ({method}): {args.model}, Oh = {args.Oh}, G = {args.G}, "
          f"lam = {args.lam}, eps = {args.eps}, grid {args.neta} x {args.nxi}, dt = {args.dt}, "
          f"t_end = {args.t_end}{' (resumed)' if resume else ''}", flush=True)
    width, last = 30, [-1.0]

    def progress(t, h_min, dt, it, speed):
        frac = min(t / args.t_end, 1.0)
        if frac - last[0] < 0.01 and t < args.t_end:
            return
        last[0] = frac
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        print(f"  [{bar}] t = {t:8.3f}  h_min = {h_min:.5f}  dt = {dt:.3g}  Newton {it:2d}  "
              f"|v| = {speed:.1e}", flush=True)

    try:
        kw = dict(eps=args.eps, n_xi=args.nxi, n_eta=args.neta, dt=args.dt,
                  t_end=args.t_end, h_break=args.h_break, rtol=args.rtol,
                  dt_max=args.dt_max, steady_speed=args.steady_speed,
                  checkpoint=out / "checkpoint.npz", checkpoint_every=args.checkpoint_every,
                  resume=resume, progress=progress)
        if method == "mixed":
            run = collapse_mixed(material, **kw)
        else:
            run = collapse(material, polymer_field=args.polymer_field, **kw)
    except ValueError as e:
        raise CLIError(str(e)) from None
    H = run.history
    cols = run.columns
    finite = np.all(np.isfinite(np.column_stack([H[k] for k in cols])), axis=1)
    np.savetxt(out / "history.csv", np.column_stack([H[k] for k in cols])[finite],
               delimiter=",", header=",".join(cols), comments="")
    np.savez(out / "snapshots.npz", t=run.snapshot_times, u=run.snapshots)
    paths = collapse_figures(run, material, out)
    summary = {"method": method, "model": args.model, "G": args.G, "Oh": args.Oh,
               "lam": str(args.lam), "eps": args.eps, "n_xi": args.nxi, "n_eta": args.neta,
               "dt": args.dt,
               "rtol": args.rtol, "t_end": args.t_end, "status": run.status, "reason": run.message,
               "t_final": float(H["t"][-1]), "h_min_final": float(H["h_min"][-1]),
               "steps": int(len(H["t"]) - 1), "rejected_steps": run.rejected,
               "wall_time_s": run.wall_time,
               "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1),
               "unknowns_per_column": run.scene.block,
               "polymer_field": ("map" if method == "mixed" else
                                 "labels" if run.scene.labels else
                                 "conformation" if run.scene.polymer else "none")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"  {run.status}: {run.message}; wrote {out}/history.csv, summary.json, "
          f"snapshots.npz, checkpoint.npz, {', '.join(p.name for p in paths)}")
    return 0 if run.status in ("steady", "breakup", "completed", "singular-map") else 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxvisco", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("rheometry", help="rheometry tour of the named models: table + figure")
    r.add_argument("--out", default="results/rheometry", help="output folder")
    r.set_defaults(func=cmd_rheometry)

    f = sub.add_parser("fit", help="fit material parameters to a CSV data file")
    f.add_argument("data", help="CSV: header row; first column t, rate or omega")
    f.add_argument("--protocol", required=True,
                   help="steady-shear, startup-shear, saos, startup-extension, "
                        "steady-extension, step-strain or caber")
    f.add_argument("--model", required=True, help=", ".join(MODELS))
    f.add_argument("--fit", required=True, help="comma-separated parameters to fit")
    f.add_argument("--fixed", help="NAME=VALUE,... parameters held fixed")
    f.add_argument("--init", help="NAME=VALUE,... starting values of fitted parameters")
    f.add_argument("--rate", type=float, help="shear or extension rate of a start-up test")
    f.add_argument("--strain", type=float, help="strain of a step-strain test")
    f.add_argument("--gamma", type=float, default=1.0, help="surface tension (caber)")
    f.add_argument("--R0", type=float, default=1.0, help="initial radius (caber)")
    f.add_argument("--method", default="levenberg-marquardt",
                   choices=["levenberg-marquardt", "adam", "lbfgs"])
    f.add_argument("--max-steps", type=int, default=200)
    f.add_argument("--json", help="write the fitted parameters and errors as JSON here")
    f.add_argument("--plot", help="figure of data against fit (default: next to --json)")
    f.set_defaults(func=cmd_fit)

    e = sub.add_parser("equilibrium", help="elastic equilibrium of the capillary thread "
                                           "(continuation in G)")
    e.add_argument("--G", type=float, action="append",
                   help="modulus mu R0/gamma (repeat for several; default 0.2 and 0.1)")
    e.add_argument("--model", default="neo-hookean", help=", ".join(ENERGIES))
    e.add_argument("--C2", type=float, default=0.1,
                   help="Mooney-Rivlin C2 (C1 = 0.5 - C2: unit small-strain modulus)")
    e.add_argument("--L", type=float, default=10.0, help="Gent extensibility")
    e.add_argument("--eps", type=float, default=0.05, help="perturbation amplitude")
    e.add_argument("--nxi", type=int, default=301, help="xi points")
    e.add_argument("--neta", type=int, default=11, help="Chebyshev eta points")
    e.add_argument("--G-start", type=float, default=100.0, help="stiff start of continuation")
    e.add_argument("--out", default="results/equilibrium", help="output folder")
    e.set_defaults(func=cmd_equilibrium)

    c = sub.add_parser("collapse", help="dynamics of the capillary thread: Eulerian (method I) "
                                        "or mixed Euler-Lagrange (method II)")
    c.add_argument("--method", default="eulerian", choices=("eulerian", "mixed"),
                   help="eulerian: method I (any model, finite lam); mixed: method II, the "
                        "Lagrangian map (lam = inf or newtonian; works at --Oh 0)")
    c.add_argument("--model", default="oldroyd-b", help=", ".join(THREAD_MODELS))
    c.add_argument("--G", type=float, default=0.0119, help="modulus mu R0/gamma")
    c.add_argument("--Oh", type=float, default=0.79, help="solvent Ohnesorge number")
    c.add_argument("--lam", default="inf", help="relaxation time (inf: the elastic limit)")
    c.add_argument("--a", type=float, default=1.0, help="Johnson-Segalman slip")
    c.add_argument("--L", type=float, default=10.0, help="FENE extensibility")
    c.add_argument("--alpha", type=float, default=0.2, help="Giesekus mobility")
    c.add_argument("--eps", type=float, default=0.05, help="perturbation amplitude")
    c.add_argument("--nxi", type=int, default=201,
                   help="xi points (Fig. 3: 101 under-resolves the thread/drop junction)")
    c.add_argument("--neta", type=int, default=9, help="Chebyshev eta points")
    c.add_argument("--dt", type=float, default=0.1,
                   help="time step (Fig. 3: lam = inf keeps the collapse's dt^2 error; the "
                        "plateau is 2.2e-3 off at dt 0.25, 3.9e-4 at 0.1, 9e-5 at 0.05)")
    c.add_argument("--t-end", type=float, default=60.0,
                   help="end time (60: the Fig. 3 thread has collapsed onto its plateau)")
    c.add_argument("--rtol", type=float, default=None,
                   help="adaptive steps by local error control (then --dt is the first step)")
    c.add_argument("--dt-max", type=float, default=None, help="largest step with --rtol")
    c.add_argument("--steady-speed", type=float, default=1e-6,
                   help="status steady once the largest speed falls below this")
    c.add_argument("--h-break", type=float, default=0.02, help="breakup threshold on h_min")
    c.add_argument("--checkpoint-every", type=float, default=120.0,
                   help="seconds of wall time between checkpoints")
    c.add_argument("--polymer-field", default="auto",
                   choices=("auto", "labels", "conformation"),
                   help="lam = inf with a = +-1: advect the reference map (labels, stable at "
                        "rest; the auto choice) or A itself (the paper's method I)")
    c.add_argument("--out", default="results/collapse", help="output folder")
    c.add_argument("--resume", help="continue the run saved in this folder")
    c.set_defaults(func=cmd_collapse)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CLIError as e:
        print(f"jaxvisco {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
