"""The ``jaxvisco`` command line: ``jaxvisco rheometry`` (demo), ``jaxvisco fit``,
``jaxvisco equilibrium`` (the elastic thread) and ``jaxvisco collapse`` (its dynamics, method I
or II); ``DESCRIPTION`` is what ``jaxvisco --help`` says of it."""

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

import numpy as np

from ..thread._defaults import (
    EQUILIBRIUM,
    EULERIAN,
    MATERIAL,
    MESHES,
    MIXED,
    POLYMER_FIELDS,
    SLENDER,
)
from ._fit import MODELS
from ._util import CLIError, _probe, _write_json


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


def _rtol(text):
    if str(text).strip().lower() in ("off", "none", "fixed"):
        return None
    return _real(positive=True)(text)


def _lam(text):
    if str(text).strip().lower() in ("inf", "infinity"):
        return "inf"
    return _real(positive=True)(text)


OUTPUT_FILES = ("arguments.json", "checkpoint.npz", "history.csv", "output.csv",
                "snapshots.npz", "summary.json")
LOCK = ".jaxvisco.lock"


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







def cmd_rheometry(args) -> int:
    from ._demo import rheometry_demo

    out = Path(args.out)
    _check_out(out, overwrite=args.overwrite)
    rheometry_demo(out)
    return 0


def cmd_fit(args) -> int:
    from ._fit import cmd_fit as run

    return run(args)


ENERGIES = ("neo-hookean", "mooney-rivlin", "gent", "lower-convected")
# the names of the same elastic limits in the rate-type vocabulary (jv.UCM(G, inf) is the
# neo-Hookean solid, jv.LCM(G, inf) the lower-convected one)
ENERGY_ALIASES = {"ucm": "neo-hookean", "oldroyd-b": "neo-hookean", "lcm": "lower-convected",
                  "oldroyd-a": "lower-convected"}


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
    from ..thread._equilibrium import elastic_equilibrium
    from ..thread._plots import equilibrium_figure

    Gs = args.G or [0.2, 0.1]
    given = getattr(args, "_given", set())
    args.model = ENERGY_ALIASES.get(args.model, args.model)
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


# the material flags each thread model reads (beyond --Oh); the elastic solids
# (neo-hookean, mooney-rivlin, gent) have lam = inf and take no --lam
MODEL_FLAGS = {"newtonian": (), "oldroyd-b": ("G", "lam"), "oldroyd-a": ("G", "lam"),
               "johnson-segalman": ("G", "lam", "a"), "fene-p": ("G", "lam", "L"),
               "fene-cr": ("G", "lam", "L"), "giesekus": ("G", "lam", "alpha"),
               "ptt": ("G", "lam", "epsilon", "xi"), "ptt-linear": ("G", "lam", "epsilon", "xi"),
               "rolie-poly": ("G", "lam", "tau_R", "beta", "delta"),
               "neo-hookean": ("G",), "mooney-rivlin": ("G", "C2"), "gent": ("G", "L")}
THREAD_MODELS = tuple(MODEL_FLAGS)
# models whose relaxation is always finite: no method II (which needs lam = inf)
FINITE_LAM = ("ptt", "ptt-linear", "rolie-poly")
MATERIAL_FLAGS = ("G", "lam", "a", "L", "alpha", "epsilon", "xi", "tau_R", "beta", "delta",
                  "C2")
FLAG = {"G": "--G", "lam": "--lam", "a": "--a", "L": "--L", "alpha": "--alpha", "Oh": "--Oh",
        "epsilon": "--epsilon", "xi": "--xi", "tau_R": "--tau-R", "beta": "--beta",
        "delta": "--delta", "C2": "--C2",
        "nxi": "--nxi", "neta": "--neta", "eps": "--eps", "dt": "--dt", "t_end": "--t-end",
        "rtol": "--rtol", "dt_max": "--dt-max", "steady_speed": "--steady-speed",
        "steady_window": "--steady-window", "h_break": "--h-break",
        "checkpoint_every": "--checkpoint-every", "checkpoint_steps": "--checkpoint-steps",
        "checkpoint_dt": "--checkpoint-dt", "polymer_field": "--polymer-field",
        "method": "--method", "model": "--model", "max_steps": "--max-steps",
        "energy_rtol": "--energy-rtol", "max_memory": "--max-memory",
        "output_dt": "--output-dt", "modes": "--modes", "mesh": "--mesh",
        "decade_steps": "--decade-steps", "fidelity": "--fidelity"}
# what a resumed run may change: when it stops and how it saves
RESUME_MAY_CHANGE = ("t_end", "max_steps", "checkpoint_every", "checkpoint_steps",
                     "checkpoint_dt", "max_memory", "cache_dir", "no_compile_cache")
# library parameter names in messages -> the flag the user typed
LIBRARY_NAMES = (("eta_s", "--Oh"), ("n_xi", "--nxi"), ("n_eta", "--neta"), ("eps", "--eps"))
# the library's names (jaxvisco.thread._defaults) -> this parser's attributes
ARG_NAMES = {name: flag[2:] for name, flag in LIBRARY_NAMES}
# where method II's defaults differ from method I's (applied to what the user did not give)
METHOD_DEFAULTS = {"mixed": {ARG_NAMES.get(k, k): v for k, v in MIXED.items()
                             if EULERIAN[k] != v}}
# where the slender-jet level's defaults differ from method I's
FIDELITY_DEFAULTS = {"1d": {ARG_NAMES.get(k, k): v for k, v in SLENDER.items()
                            if EULERIAN[k] != v}}


def _as_flags(message: str) -> str:
    import re

    for name, flag in LIBRARY_NAMES:  # the subject of the message and its bounds only
        message = re.sub(rf"^{name}(?!\w)", flag, message)
        message = re.sub(rf"(?<=[<=] ){name}(?= [<=])", flag, message)
    return message


def _thread_material(args):
    import jaxvisco

    given = getattr(args, "_given", set())
    extra = [FLAG[k] for k in MATERIAL_FLAGS
             if k in given and k not in MODEL_FLAGS[args.model]]
    if extra:
        raise CLIError(f"{', '.join(extra)} {'does' if len(extra) == 1 else 'do'} not apply to "
                       f"--model {args.model}"
                       + (" (an elastic solid: lam = inf)" if "--lam" in extra
                          and args.model in ENERGIES else ""))
    if args.modes is not None:
        return _spectrum_material(args, given)
    lam = math.inf if args.lam == "inf" else float(args.lam)
    if args.model in FINITE_LAM and math.isinf(lam):
        raise CLIError(f"--model {args.model} needs a finite --lam (its relaxation law has no "
                       f"elastic limit here; use oldroyd-b or an elastic model for lam = inf)")
    if args.model == "newtonian":
        return jaxvisco.Newtonian(args.Oh)
    if args.model == "oldroyd-b":
        return jaxvisco.OldroydB(args.G, lam, args.Oh)
    if args.model == "oldroyd-a":
        return jaxvisco.OldroydA(args.G, lam, args.Oh)
    if args.model in ("ptt", "ptt-linear"):
        return jaxvisco.PTT(args.G, lam, args.epsilon, args.xi, args.Oh,
                            kind="linear" if args.model == "ptt-linear" else "exponential")
    if args.model == "rolie-poly":
        if not args.tau_R < lam:
            raise CLIError(f"--tau-R {args.tau_R:g} must be below --lam {lam:g} (the Rouse "
                           f"time is shorter than the reptation time)")
        return jaxvisco.RoliePoly(args.G, lam, args.tau_R, args.beta, args.delta, args.Oh)
    if args.model == "neo-hookean":
        return jaxvisco.Material(energy=jaxvisco.NeoHookean(args.G), eta_s=args.Oh)
    if args.model == "mooney-rivlin":
        if not 0 <= args.C2 < 0.5:
            raise CLIError("--C2 must satisfy 0 <= C2 < 0.5 (in units of --G: C1 = G (1/2 - "
                           "C2), so that the small-strain modulus is G)")
        return jaxvisco.Material(energy=jaxvisco.MooneyRivlin(args.G * (0.5 - args.C2),
                                                              args.G * args.C2), eta_s=args.Oh)
    if args.model == "gent":
        return jaxvisco.Material(energy=jaxvisco.Gent(args.G, args.L), eta_s=args.Oh)
    if args.model == "johnson-segalman":
        return jaxvisco.JohnsonSegalman(args.G, lam, args.a, args.Oh)
    if args.model == "fene-p":
        return jaxvisco.FENEP(args.G, lam, args.L, args.Oh)
    if args.model == "fene-cr":
        return jaxvisco.FENECR(args.G, lam, args.L, args.Oh)
    return jaxvisco.Giesekus(args.G, lam, args.alpha, args.Oh)


def _spectrum_material(args, given):
    """``--modes G1:lam1,G2:lam2,...``: a spectrum of upper-convected (Oldroyd-B) modes with
    the solvent ``--Oh``."""
    import jaxvisco

    if args.model != "oldroyd-b":
        raise CLIError(f"--modes is a spectrum of upper-convected modes: use it with --model "
                       f"oldroyd-b, not {args.model}")
    clash = [FLAG[k] for k in ("G", "lam") if k in given]
    if clash:
        raise CLIError(f"--modes gives each mode's G and lam: not with {', '.join(clash)}")
    if getattr(args, "method", "eulerian") == "mixed":
        raise CLIError("--modes needs --method eulerian (method II carries one map, no "
                       "conformation tensor per mode)")
    modes = []
    for k, item in enumerate(args.modes.split(","), start=1):
        G, sep, lam = item.partition(":")
        try:
            G = float(G)
            lam = math.inf if lam.strip().lower() in ("inf", "infinity") else float(lam)
        except ValueError:
            raise CLIError(f"--modes: mode {k} is {item!r}; expected G:lam (e.g. "
                           f"0.01:10,0.002:1)") from None
        if not sep or not (math.isfinite(G) and G > 0 and lam > 0):
            raise CLIError(f"--modes: mode {k} is {item!r}; expected G:lam with G > 0 and "
                           f"lam > 0 (or inf)")
        modes.append(jaxvisco.OldroydB(G, lam))
    return jaxvisco.MultiMode(modes, eta_s=args.Oh)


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


def _filament(args) -> int:
    """``--fidelity 0d``: the filament balance of the CaBER protocol
    (:func:`jaxvisco.rheometry.caber`) from the scene's neck, R0 = 1 - eps, at rest with
    A = I: the thinning of a cylinder, no bridge and no drops. history.csv (t, h_min),
    summary.json and h_min.png as for the other levels; no checkpoint (it takes seconds)."""
    given = getattr(args, "_given", set())
    for name in ("method", "neta", "nxi", "mesh", "polymer_field", "resume", "decade_steps",
                 "dt", "rtol", "dt_max", "checkpoint_every", "checkpoint_steps",
                 "checkpoint_dt", "output_dt"):
        if name in given:
            raise CLIError(f"{FLAG.get(name, '--' + name.replace('_', '-'))} does not apply "
                           f"to --fidelity 0d (the filament ODE of the CaBER protocol)")
    import jaxvisco.rheometry as rheometry

    out = Path(args.out)
    try:
        material = _thread_material(args)
    except ValueError as e:
        raise CLIError(_as_flags(str(e))) from None
    _check_out(out, overwrite=args.overwrite, resume=False)
    ts = np.linspace(0.0, args.t_end, 4001)
    try:
        c = rheometry.caber(material, ts, R0=1 - args.eps, r_min=args.h_break / (1 - args.eps))
    except ValueError as e:
        raise CLIError(_as_flags(str(e))) from None
    R = np.asarray(c.radius)
    keep = np.isfinite(R) & (R > 0)
    t_break = float(c.t_breakup)
    status = ("failed" if not bool(c.success) else
              "breakup" if np.isfinite(t_break) else "completed")
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "history.csv", np.column_stack([ts[keep], R[keep]]), delimiter=",",
               header="t,h_min", comments="")
    summary = {"method": "filament", "fidelity": "0d", "model": args.model,
               **({"modes": args.modes} if args.modes else
                  {k: getattr(args, k) for k in MODEL_FLAGS[args.model]}),
               "Oh": args.Oh, "eps": args.eps, "t_end": args.t_end, "status": status,
               "reason": {"failed": "the ODE solver stopped early (its step limit); the radii "
                                    "it reached are kept",
                          "breakup": f"h_min < {args.h_break:g} at t = {t_break:.6g}",
                          "completed": f"reached t = {args.t_end:g}"}[status],
               "t_final": float(ts[keep][-1]), "h_min_final": float(R[keep][-1]),
               "pinch_time": t_break if np.isfinite(t_break) else "inf"}
    _write_json(out / "summary.json", summary)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.semilogy(ts[keep], R[keep])
    ax.set(xlabel="t", ylabel="h_min", title=f"filament (0D): {status}")
    fig.tight_layout()
    fig.savefig(out / "h_min.png", dpi=120)
    plt.close(fig)
    print(f"jaxvisco collapse (0d): {status} at t = {summary['t_final']:.6g}, h_min = "
          f"{summary['h_min_final']:.4g}; wrote {out}/history.csv, summary.json, h_min.png")
    return 0 if status != "failed" else 3


def cmd_collapse(args) -> int:
    # until the run's own handlers take over (they stop after a step and save), SIGINT and
    # SIGTERM end the launch cleanly: the lock is released and nothing half-written stays
    # (only a main thread may set them: a sweep's dask worker runs collapse in a thread)
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    old = ({sig: signal.signal(sig, _interrupt_now) for sig in (signal.SIGINT, signal.SIGTERM)}
           if main_thread else {})
    from .._compile_cache import enable_for_cli

    enable_for_cli(args)  # before anything compiles: JAX sets the cache up once
    try:
        return _collapse(args)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def apply_defaults(args) -> None:
    """The defaults of the fidelity (1d) or method (mixed) for the flags the user did not
    give; refuses the 2D flags at the 1D level."""
    given = getattr(args, "_given", set())
    if args.fidelity == "1d":
        for flag, name in (("--method", "method"), ("--neta", "neta")):
            if name in given:
                raise CLIError(f"{flag} applies to --fidelity 2d (the slender-jet level "
                               f"has no cross-section)")
    defaults = FIDELITY_DEFAULTS.get(args.fidelity) or METHOD_DEFAULTS.get(args.method, {})
    for k, v in defaults.items():
        if k not in given:
            setattr(args, k, v)


def _collapse(args) -> int:
    from ..thread import _threadrun
    from ..thread._eulerian import Scene, collapse
    from ..thread._mixed import MixedScene, collapse_mixed
    from ..thread._plots import collapse_figures
    from ..thread._slender import SlenderScene, collapse_slender

    if args.fidelity == "0d":
        return _filament(args)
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
        apply_defaults(args)
    slender = args.fidelity == "1d"
    method = "slender" if slender else args.method
    if method == "mixed" and args.polymer_field != "auto":
        raise CLIError("--polymer-field applies to --method eulerian only (method II carries "
                       "the map)")
    if args.decade_steps is not None and args.mesh == "fixed":
        raise CLIError("--decade-steps applies to --mesh moving or thinning (a thinning "
                       "thread)")
    if slender and args.polymer_field in ("labels", "sqrt-conformation"):
        raise CLIError(f"--polymer-field {args.polymer_field} applies to --fidelity 2d; the "
                       f"slender-jet level carries A or its logarithm")
    if args.model == "newtonian" and args.polymer_field != "auto":
        raise CLIError("--polymer-field does not apply to --model newtonian (no polymer)")
    if args.dt_max is not None and args.rtol is None:
        raise CLIError("--dt-max applies to adaptive steps: not with --rtol off")
    try:
        material = _thread_material(args)
        if slender:
            scene = SlenderScene(material, n_xi=args.nxi, eps=args.eps,
                                 polymer_field=args.polymer_field, mesh=args.mesh)
        elif method == "mixed":  # its own checks (lam = inf, a = +-1)
            scene = MixedScene(material, n_xi=args.nxi, n_eta=args.neta, eps=args.eps,
                               mesh=args.mesh)
        else:
            scene = Scene(material, n_xi=args.nxi, n_eta=args.neta, eps=args.eps,
                          polymer_field=args.polymer_field, mesh=args.mesh)
    except ValueError as e:
        raise CLIError(_as_flags(str(e))) from None
    bound = args.dt if args.rtol is None else (args.dt_max or _threadrun.DT_MAX)
    if args.t_end / bound > args.max_steps:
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
        what = (f"modes {args.modes}" if args.modes else "no polymer"
                if args.model == "newtonian" else f"G = {args.G}, lam = {args.lam}")
        print(f"jaxvisco collapse ({method}): {args.model}, Oh = {args.Oh}, {what}, "
              f"eps = {args.eps}, grid {'1D' if slender else args.neta} x {args.nxi}, "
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
                  handle_signals=True, quiet=True,  # the CLI says "compiling ..." itself
                  resume=out / "checkpoint.npz" if resume else None,
                  progress=progress, output_dt=args.output_dt)
        try:
            more = {} if args.decade_steps is None else {"decade_steps": args.decade_steps}
            if slender:
                kw.pop("n_eta")
                run = collapse_slender(material, polymer_field=args.polymer_field,
                                       mesh=args.mesh, **more, **kw)
            elif method == "mixed":
                run = collapse_mixed(material, mesh=args.mesh, **more, **kw)
            else:
                run = collapse(material, polymer_field=args.polymer_field, mesh=args.mesh,
                               **more, **kw)
        except ValueError as e:
            raise CLIError(_as_flags(str(e))) from None
        H = run.history
        np.savez(out / "snapshots.npz", t=run.snapshot_times, u=run.snapshots)
        written = ["history.csv"]
        if run.output is not None:
            cols = list(run.output)
            np.savetxt(out / "output.csv", np.column_stack([run.output[k] for k in cols]),
                       delimiter=",", header=",".join(cols), comments="")
            written.append("output.csv")
        paths = collapse_figures(run, material, out)
        summary = {"method": method, "fidelity": args.fidelity, "model": args.model,
                   **({"modes": args.modes} if args.modes else
                      {k: getattr(args, k) for k in MODEL_FLAGS[args.model]}),
                   "Oh": args.Oh, "eps": args.eps, "n_xi": args.nxi,
                   "n_eta": None if slender else args.neta,
                   "dt": args.dt, "rtol": args.rtol, "t_end": args.t_end,
                   "status": run.status, "reason": run.message,
                   "mesh": args.mesh,
                   "t_final": float(H["t"][-1]), "h_min_final": float(H["h_min"][-1]),
                   "pinch_time": _threadrun._number(run.pinch_time),
                   "neck_points_final": int(H["neck_points"][-1]),
                   "steps": int(len(H["t"]) - 1), "rejected_steps": run.rejected,
                   "wall_time_s": run.wall_time,
                   "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1),
                   "unknowns_per_column": run.scene.block,
                   "polymer_field": ("map" if method == "mixed" else
                                     run.scene.polymer_field),
                   "record": run.record}
        _write_json(out / "summary.json", summary)
    if run.status == "interrupted":
        print(f"  {run.message}: saved; continue with jaxvisco collapse --resume {out}",
              file=sys.stderr, flush=True)
        return 130
    print(f"  {run.status}: {run.message}; wrote {out}/{', '.join(written)}, summary.json, "
          f"snapshots.npz, checkpoint.npz, {', '.join(p.name for p in paths)}")
    return 0 if run.status in ("steady", "breakup", "completed", "singular-map") else 3


# argparse types the commands share
real, positive, count = _real(), _real(positive=True), _count
OVERWRITE = dict(action="store_true", help="replace the results already in --out")


DESCRIPTION = ("Differentiable elastic and viscoelastic materials and capillary threads: "
               "the rheometry tour, fits of material parameters to data, the elastic "
               "equilibrium of a thread and its dynamics (methods I and II). "
               "'jaxvisco COMMAND --help' for each command's options.")


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help (argparse's defaults formatter)."""


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = _Parser(prog="jaxvisco", description=DESCRIPTION, formatter_class=_Help)
    p.add_argument("--version", action="version", version=f"jaxvisco {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def command(name, **kw):
        c = sub.add_parser(name, description=kw.get("help"), formatter_class=_Help, **kw)
        c.register("action", None, _Store)
        c.register("action", "store", _Store)
        return c

    for add in (_add_rheometry, _add_fit, _add_equilibrium, _add_collapse, _add_sweep):
        add(command)
    return p


def _cache_flags(command) -> None:
    command.add_argument("--no-compile-cache", action="store_true",
                         help="do not use JAX's persistent compilation cache")
    command.add_argument("--cache-dir", help="folder of the compilation cache (default: "
                                             "~/.cache/jaxvisco)")


def _add_rheometry(command) -> None:
    r = command("rheometry", help="rheometry tour of the named models: table + figure")
    r.add_argument("--out", default="results/rheometry", help="output folder")
    r.add_argument("--overwrite", **OVERWRITE)
    r.set_defaults(func=cmd_rheometry)


def _add_fit(command) -> None:
    f = command("fit", help="fit material parameters to one or several CSV data files")
    f.add_argument("data", nargs="?",
                   help="CSV: header row; first column t, rate or omega (with --protocol); "
                        "- reads standard input")
    f.add_argument("--data", dest="datasets", action="append", metavar="PATH:PROTOCOL[:k=v]",
                   help="a data set of a joint fit, with its protocol and conditions, e.g. "
                        "s1.csv:startup-shear:rate=1 (repeat for several); a column "
                        "NAME_err gives per-point standard deviations")
    f.add_argument("--spec", help="a TOML fit specification: model, fit, fixed, init, modes "
                                  "and [[data]] tables (file, protocol, conditions, columns)")
    f.add_argument("--protocol",
                   help="steady-shear, startup-shear, saos, startup-extension, "
                        "steady-extension, step-strain, creep, laos or caber")
    f.add_argument("--model", help=", ".join(MODELS))
    f.add_argument("--modes", help="N or auto: a discrete spectrum of N upper-convected modes "
                                   "(maxwell, oldroyd-b); auto chooses N by --criterion")
    f.add_argument("--criterion", default="bic", choices=("aic", "bic"),
                   help="information criterion of --modes auto")
    f.add_argument("--fit", help="comma-separated parameters to fit")
    f.add_argument("--per-experiment", metavar="NAMES",
                   help="fitted parameters that each data set has its own of (lam: lam@1, "
                        "lam@2, ... numbered as the --data options); NAME@k in --fit names "
                        "one directly")
    f.add_argument("--fixed", help="NAME=VALUE,... parameters held fixed")
    f.add_argument("--init", help="NAME=VALUE,... starting values of fitted parameters")
    f.add_argument("--rate", type=real, help="shear or extension rate of a start-up test")
    f.add_argument("--strain", type=real, help="strain of a step-strain test, amplitude of "
                                               "LAOS")
    f.add_argument("--stress", type=real, help="stress of a creep test")
    f.add_argument("--omega", type=positive, help="angular frequency of LAOS")
    f.add_argument("--gamma", type=positive, default=1.0, help="surface tension (caber)")
    f.add_argument("--R0", type=positive, default=1.0, help="initial radius (caber)")
    f.add_argument("--method", default="levenberg-marquardt",
                   choices=["levenberg-marquardt", "adam", "lbfgs"],
                   help="the optimiser: levenberg-marquardt (optimistix, forward-mode "
                        "Jacobians; fastest for a handful of parameters), or adam or lbfgs "
                        "(optax, reverse-mode gradients)")
    f.add_argument("--max-steps", type=count(1), default=200,
                   help="most optimiser steps (a fit that stops there is reported as not "
                        "converged)")
    f.add_argument("--weighting", default="auto", choices=("auto", "rms", "relative"),
                   help="scale of data without NAME_err: each point's magnitude (relative "
                        "errors) or each observable's RMS; auto: relative for data of one "
                        "sign spanning more than a decade, else the RMS (--modes: relative)")
    f.add_argument("--absolute-sigma", action="store_true",
                   help="take the NAME_err columns as absolute standard deviations (standard "
                        "errors not rescaled by chi2_red)")
    f.add_argument("--json", help="write the fitted parameters and errors as JSON here "
                                  "('-': to stdout, the report to stderr)")
    f.add_argument("--plot", help="figure of data against fit (default: next to --json)")
    _cache_flags(f)
    f.set_defaults(func=cmd_fit)


def _add_equilibrium(command) -> None:
    e = command("equilibrium", help="elastic equilibrium of the capillary thread "
                                    "(continuation in G)")
    e.add_argument("--G", type=positive, action="append",
                   help="modulus mu R0/gamma (repeat for several; default 0.2 and 0.1)")
    e.add_argument("--model", default="neo-hookean",
                   help=", ".join(ENERGIES) + "; ucm and oldroyd-b (lam = inf) are "
                        "neo-hookean, lcm and oldroyd-a lower-convected")
    e.add_argument("--C2", type=real, default=0.1,
                   help="Mooney-Rivlin C2 (C1 = 0.5 - C2: unit small-strain modulus)")
    e.add_argument("--L", type=_real(lower=math.sqrt(3), lower_open=True), default=10.0,
                   help="Gent extensibility (L^2 > 3)")
    e.add_argument("--eps", type=real, default=EQUILIBRIUM["eps"], help="perturbation amplitude")
    e.add_argument("--nxi", type=count(5), default=EQUILIBRIUM["n_xi"], help="xi points")
    e.add_argument("--neta", type=count(3), default=EQUILIBRIUM["n_eta"],
                   help="Chebyshev eta points")
    e.add_argument("--G-start", type=positive, default=EQUILIBRIUM["G_start"],
                   help="stiff start of continuation")
    e.add_argument("--out", default="results/equilibrium", help="output folder")
    e.add_argument("--overwrite", **OVERWRITE)
    e.set_defaults(func=cmd_equilibrium)


def _add_collapse(command) -> None:
    c = command("collapse", help="dynamics of the capillary thread: Eulerian (method I) "
                                 "or mixed Euler-Lagrange (method II)")
    c.add_argument("--fidelity", default="2d", choices=("0d", "1d", "2d"),
                   help="2d: the axisymmetric thread (--method); 1d: the slender-jet "
                        "equations on the same scene and material (h, v and the "
                        "conformation per axial point; default --nxi 801); 0d: the "
                        "filament ODE of the CaBER protocol from the neck (1 - eps)")
    c.add_argument("--method", default="eulerian", choices=("eulerian", "mixed"),
                   help="eulerian: method I (any model, finite lam); mixed: method II, the "
                        "Lagrangian map (lam = inf or newtonian; works at --Oh 0)")
    c.add_argument("--model", default="oldroyd-b", choices=THREAD_MODELS)
    c.add_argument("--G", type=positive, default=MATERIAL["G"], help="modulus mu R0/gamma")
    c.add_argument("--modes", metavar="G:LAM,...",
                   help="a spectrum of upper-convected modes, each G:lam (lam may be inf), "
                        "with --model oldroyd-b in place of --G and --lam")
    c.add_argument("--Oh", type=_real(lower=0.0), default=MATERIAL["Oh"],
                   help="solvent Ohnesorge number")
    c.add_argument("--lam", type=_lam, default=MATERIAL["lam"],
                   help="relaxation time (inf: the elastic limit)")
    c.add_argument("--a", type=_real(lower=-1.0, upper=1.0), default=1.0,
                   help="Johnson-Segalman slip, -1 <= a <= 1")
    c.add_argument("--L", type=_real(lower=math.sqrt(3), lower_open=True), default=10.0,
                   help="FENE extensibility (L^2 > 3)")
    c.add_argument("--alpha", type=_real(lower=0.0, upper=1.0), default=0.2,
                   help="Giesekus mobility")
    c.add_argument("--epsilon", type=_real(lower=0.0), default=0.1,
                   help="PTT extensibility parameter")
    c.add_argument("--xi", type=_real(lower=0.0, upper=2.0), default=0.0,
                   help="PTT slip parameter (the Gordon-Schowalter xi)")
    c.add_argument("--tau-R", type=positive, default=0.05,
                   help="Rolie-Poly Rouse time (below --lam, the reptation time)")
    c.add_argument("--beta", type=_real(lower=0.0), default=0.0,
                   help="Rolie-Poly convective constraint release")
    c.add_argument("--delta", type=real, default=-0.5, help="Rolie-Poly CCR exponent")
    c.add_argument("--C2", type=_real(lower=0.0), default=0.1,
                   help="Mooney-Rivlin C2 in units of --G (C1 = G (1/2 - C2))")
    c.add_argument("--eps", type=real, default=EULERIAN["eps"], help="perturbation amplitude")
    c.add_argument("--nxi", type=count(5), default=EULERIAN["n_xi"],
                   help="xi points (axial), on the half period from neck to bulge")
    c.add_argument("--neta", type=count(3), default=EULERIAN["n_eta"],
                   help="Chebyshev eta points")
    c.add_argument("--dt", type=positive, default=EULERIAN["dt"],
                   help="the first step, or with --rtol off every step")
    c.add_argument("--t-end", type=positive, default=EULERIAN["t_end"],
                   help="end time; the run stops earlier when steady (--steady-speed)")
    c.add_argument("--max-steps", type=count(1), default=EULERIAN["max_steps"],
                   help="most accepted steps; a run that cannot reach --t-end is refused")
    c.add_argument("--rtol", type=_rtol, default=EULERIAN["rtol"],
                   help="adaptive steps: the local error relative to the largest change "
                        "of each field since the start, --dt the first step; off: fixed "
                        "steps (the default of --method mixed, with --dt 0.1 --t-end 60)")
    c.add_argument("--output-dt", type=positive, default=None,
                   help="also write output.csv: the history's diagnostics every this much "
                        "time, from BDF2's interpolant (the steps are not forced onto it)")
    c.add_argument("--dt-max", type=positive, default=None,
                   help="largest step with --rtol (none given: 10)")
    c.add_argument("--steady-speed", type=positive, default=EULERIAN["steady_speed"],
                   help="status steady once the largest speed stays below this ...")
    c.add_argument("--steady-window", type=_real(lower=0.0), default=EULERIAN["steady_window"],
                   help="... for this long (time units)")
    c.add_argument("--energy-rtol", type=positive, default=EULERIAN["energy_rtol"],
                   help="stop as unstable when the free energy rises faster than this "
                        "fraction of E(0) per unit time")
    c.add_argument("--h-break", "--h-stop", type=positive, default=EULERIAN["h_break"],
                   help="status breakup once h_min falls below this (the summary gives the "
                        "extrapolated pinch time)")
    c.add_argument("--mesh", default="fixed", choices=MESHES,
                   help="axial points: fixed and uniform (the Fig. 3 scene), moving with "
                        "the thread (equidistributed on its radius and slope: pinch-off), or "
                        "thinning (moving, weighted for a uniform thread and its corner at "
                        "the drop: the elasto-capillary thread)")
    c.add_argument("--decade-steps", type=positive, default=None,
                   help="with --mesh moving: at least this many steps per decade of h_min "
                        "(default 20)")
    c.add_argument("--checkpoint-every", type=positive, default=EULERIAN["checkpoint_every"],
                   help="seconds of wall time between checkpoints (also at the start, on "
                        "Ctrl-C and at the end)")
    c.add_argument("--checkpoint-steps", type=count(1), default=None,
                   help="also checkpoint every this many steps")
    c.add_argument("--checkpoint-dt", type=positive, default=None,
                   help="also checkpoint every this much simulated time")
    c.add_argument("--max-memory", type=positive, default=None,
                   help="GB the run may use (default: 80%% of this machine)")
    c.add_argument("--polymer-field", default="auto", choices=POLYMER_FIELDS,
                   help="what method I carries for the polymer: the reference map (labels: "
                        "lam = inf with a = +-1 only, stable at rest), A itself (the paper's "
                        "method I), or its square root or logarithm (positive definite, of "
                        "order one while A grows by decades); auto: labels where they apply, "
                        "the logarithm at finite --lam, else A")
    c.add_argument("--out", default="results/collapse", help="output folder")
    c.add_argument("--overwrite", **OVERWRITE)
    c.add_argument("--resume", help="continue the run saved in this folder (with a later "
                                    "--t-end, say)")
    _cache_flags(c)
    c.set_defaults(func=cmd_collapse)


def cmd_sweep(args) -> int:
    from ._sweep import cmd_sweep as run

    return run(args)


def _add_sweep(command):
    s = command("sweep", help="run a thread scene over a grid of parameters (a TOML spec: "
                              "[scene] collapse options, [sweep] swept values, [record] times) "
                              "into one results table and a regime map")
    s.add_argument("spec", help="the sweep's TOML specification")
    s.add_argument("--out", default="results/sweep", help="output folder (a sweep run again "
                                                          "with it skips the points done)")
    s.add_argument("--workers", type=count(1), default=os.cpu_count() or 1,
                   help="local worker processes (default: the number of cores)")
    s.add_argument("--scheduler", help="address of a dask.distributed scheduler to run the "
                                       "points on instead (pip install -e '.[sweep]')")
    _cache_flags(s)
    s.set_defaults(func=cmd_sweep)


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
