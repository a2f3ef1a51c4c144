"""Write docs/performance.md from benchmarks/results/*.json, so that the page's numbers are
the committed benchmark results and nothing else (``--check``: exit 1 when the page differs
from what the JSON gives; ``tests/test_docs.py`` runs it).

    python docs/make_performance.py [--check]
"""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "performance.md"


def _load(name):
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _fmt(v, digits=3):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v == 0:
            return "0"
        a = abs(v)
        if 1e-3 <= a < 1e5:
            text = f"{v:.{digits}g}"
            return f"{v:.0f}" if "e" in text else text
        return f"{v:.{max(digits - 1, 1)}e}"
    return str(v)


class P:
    """A value shown to ``digits`` significant digits in a table."""

    def __init__(self, value, digits=6):
        self.value, self.digits = value, digits


def _cell(c):
    text = _fmt(c.value, c.digits) if isinstance(c, P) else c if isinstance(c, str) else _fmt(c)
    return text.replace("|", "\\|")


def _table(head, rows):
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _source(name, parts, data):
    """Where a table comes from: the JSON, the command that writes it (``parts`` its
    ``--parts``, or ``None`` for the script's own arguments) and the machine."""
    machine = data.get("machine", "")
    args = f" --parts {parts}" if parts else ""
    return (f"\n*From `benchmarks/results/{name}.json` (`python benchmarks/{name}.py{args}`), "
            f"machine `{machine}`.*\n")


def _main_job(e):
    a = e["adaptive"]
    rows = [(r["config"], "off" if r["rtol"] is None else _fmt(r["rtol"]), r["steps"],
             r["factorizations"], r.get("newton_iterations"), r["wall_s"],
             r["h_min_60_error"], r["status"]) for r in a["runs"]]
    return [f"## The main job's scene and its step control\n\n"
            f"The Fig. 3 scene on {a['grid']} to steady (largest speed below 1e-5): each row "
            f"switches on one change of the step control. Stepping time is that of a second "
            f"run in the same process (compiled code reused); the h_min(60) error is against "
            f"the dt -> 0 value from fixed steps, {_fmt(a['h_min_60_dt_to_0'], 7)}.\n",
            _table(["step control", "rtol", "steps", "factorizations", "Newton iterations",
                    "stepping s", "h_min(60) error", "status"], rows),
            _source("eulerian", "adaptive", e)]


def _linear(e):
    L = e["linear"]
    rows = [(r["material"], r["steps"], r["accepted_steps"], r["rejected"], P(r["rate"]),
             P(r["theory"]), r["error_vs_theory"]) for r in L["runs"]]
    return [f"## The linear regime\n\nGrowth rate of a perturbation of eps = {L['eps']} on "
            f"{L['grid']}, fitted over t in {L['window']}, against the Rayleigh-Chandrasekhar "
            f"rate.\n", _table(["material", "steps", "accepted", "rejected", "rate", "theory",
                                "relative error"], rows), _source("eulerian", "linear", e)]


def _paper_fig3(e):
    rows = []
    for key, label in (("fig3_paper", "adaptive (rtol 1e-4), two-ended factor"),
                       ("fig3_paper_scan", "adaptive, one-scan factor"),
                       ("fig3_paper_coloured", "adaptive, coloured assembly"),
                       ("fig3_paper_fixed_dt", "fixed dt = 0.05")):
        r = e.get(key)
        if r:
            rows.append((label, r["steps"], r["factorizations"], r["wall_s"],
                         P(r["h_min_final"]), r["h_min_difference_to_equilibrium"],
                         r["peak_rss_gib"]))
    return ["## The paper's Fig. 3 run, 22 x 1000 to t = 100\n",
            _table(["run", "steps", "factorizations", "wall s (with compile)", "h_min(100)",
                    "minus the 11 x 1001 equilibrium", "peak GiB"], rows),
            _source("eulerian", "fig3 fig3-scan fig3-coloured fig3-fixed", e)]


def _steps(e, m):
    rows = [(r["grid"], r["unknowns_per_column"], r["step_s"], r["step_s_reusing_factors"],
             r["step_s_factoring"], r["compile_s"], r["peak_rss_gib"]) for r in e["steps"]]
    mn = e["minimal"]
    mrows = [(k, v["unknowns_per_column"], v["step_s"], v["step_s_factoring"], v["compile_s"])
             for k, v in mn.items() if isinstance(v, dict)]
    xrows = [(r["method"], r["grid"], r["unknowns_per_column"], r["step_s"],
              r["newton_per_step"], r["factorizations_per_step"], r["compile_s"])
             for r in m["steps"]]
    return ["## Cost per step\n\nMethod I, labels, dt = 0.05:\n",
            _table(["grid", "unknowns per column", "s per step", "reusing factors",
                    "factoring", "compile s", "peak GiB"], rows),
            _source("eulerian", "steps", e),
            "\nModel only what a scene needs: the Newtonian thread against the same liquid "
            "carrying passive polymer labels:\n",
            _table(["scene", "unknowns per column", "s per step", "factoring step s",
                    "compile s"], mrows), _source("eulerian", "minimal", e),
            "\nMethod II against method I on the Fig. 3 scene (dt = 0.01, 8 steps):\n",
            _table(["method", "grid", "unknowns per column", "s per step", "Newton per step",
                    "factorizations per step", "compile s"], xrows),
            _source("mixed", "steps", m)]


def _orders(e, m, q):
    rows = []
    for name in ("xi", "eta", "dt"):
        c = e["convergence"][name]
        rows.append(("method I", name, ", ".join(r["grid"] + (f" dt {r['dt']}" if name == "dt"
                                                             else "") for r in c["runs"]),
                     "; ".join(", ".join(_fmt(x) for x in o) for o in c["observed_orders"])))
    for name in ("xi", "eta", "dt"):
        c = m["convergence"][name]
        rows.append(("method II (solid)", name, ", ".join(
            f"{r['n_eta']}x{r['n_xi']}" + (f" dt {r['dt']}" if name == "dt" else "")
            for r in c["rows"]), _fmt(c["observed_order_h_min"]) if c["observed_order_h_min"]
            else f"spectral (Richardson ratio {_fmt(c['richardson_ratio_h_min'])})"))
    qc = q["convergence"]
    rows.append(("equilibrium, G = 0.1", "xi", ", ".join(qc["xi_errors_G0.1"]),
                 _fmt(qc["xi_order_G0.1"])))
    return ["## Convergence orders\n\nObserved orders of h_min under refinement (method I: at "
            "t = 16 and 22; method II: the elastic solid at t = 8; the equilibrium against "
            "11 x 2001). FD4 in xi gives 4, BDF2 in dt 2, Chebyshev in eta spectral.\n",
            _table(["method", "refined", "runs", "observed order"], rows),
            _source("eulerian", "convergence", e) + " " + _source("mixed", "convergence", m)
            + " " + _source("equilibrium", "convergence", q)]


def _models(e):
    rows = []
    for part in ("models", "extremes"):
        for k, r in e[part].items():
            rows.append((k, r["status"], P(r["t_final"], 4), P(r["h_min_final"], 4), r["steps"],
                         r["rejected"], r["wall_s"]))
    return ["## Models and extremes (9 x 201, fixed steps)\n\nWhere the fixed uniform axial "
            "mesh stops: a `failed` status here is the energy monitor (the discretisation "
            "going unstable in an unresolved neck or junction), with the last good state "
            "kept.\n", _table(["run", "status", "stopped at t", "h_min there", "steps",
                               "rejected", "wall s"], rows),
            _source("eulerian", "models extremes", e)]


def _equilibrium(q, f):
    rows = [(r["grid"], min(r["G"]), r["status"], r["wall_s"], r["compile_s"], r["attempts"],
             r["rejected"], P(r["h_min"].get(str(min(r["G"]))))) for r in q["timing"]]
    out = ["## The elastic equilibrium\n",
           _table(["grid", "continued to G", "status", "wall s", "compile s", "attempts",
                   "rejected", "h_min"], rows), _source("equilibrium", "timing", q)]
    if f:
        eq, m1 = f["equilibrium"], f["method1"]
        out += ["\nFig. 5 at the paper's resolution:\n",
                _table(["run", "grid", "wall s", "h_min", "status"],
                       [("equilibrium, continued from G = 100", eq["grid"],
                         eq["continuation_wall_s"], P(eq["h_min"]), eq["status"]),
                        (f"method I, dt = {m1['dt']}, to t = 200", m1["grid"], m1["wall_s"],
                         P(m1["h_min"]), m1["status"])]),
                f"\nThe two shapes differ by at most {_fmt(m1['shape_max_difference'])} (at "
                f"z = {_fmt(m1['shape_max_difference_at_z'])}), h_min by "
                f"{_fmt(m1['h_min_difference'])}.\n",
                _source("fig5", None, f).rstrip() + " Method I ran to t = 200 (`--t-end 200`).\n"]
    return out


def _methods(m, r):
    f8 = m["fig8"]
    rows = []
    for key, label in (("fig3_scene", "Fig. 3 scene"), ("newtonian", "Newtonian")):
        c = f8[key]
        for meth in ("mixed", "eulerian"):
            x = c[meth]
            rows.append((label, c.get("grid", f8["grid"]), c["dt"], meth, x["status"],
                         P(x["t_final"], 5), P(x["h_min_final"]), x["wall_s"]))
    out = ["## Method II against method I\n", _table(
        ["scene", "grid", "dt", "method", "status", "t final", "h_min final", "wall s"], rows),
        f"\nLargest h_min difference: {_fmt(f8['fig3_scene']['max_h_min_difference'])} (Fig. 3 "
        f"scene, to t = 200), {_fmt(f8['newtonian']['max_h_min_difference'])} (Newtonian, to "
        f"t = {_fmt(f8['newtonian']['compared_to_t'])}).", _source("mixed", "fig8", m)]
    if r:
        rows = [(x["grid"], x["dt"], x["status"], x["t_final"], x["steps"], x["factorizations"],
                 x["wall_s"], x["max_speed_at"].get("1000"), P(x["h_min_at"].get("1000")))
                for x in r["long"]]
        out += ["\n## The rest state to t = 1000 (labels, fixed dt)\n", _table(
            ["grid", "dt", "status", "t final", "steps", "factorizations", "wall s",
             "largest speed at t = 1000", "h_min at t = 1000"], rows),
            _source("rest_state", "long", r)]
    return out


def _pinch(p):
    n = p["newtonian"]
    laws = n["laws"]
    rows = []
    for key, runs in n["scenes"].items():
        for x in runs:
            rates = ", ".join(f"{_fmt(r['rate'])}" for r in x["rates"])
            rows.append((key, x["grid"], x["mesh"], x["status"], x["h_min_reached"],
                         P(x["t_final"]), x["steps"], x["neck_points_min"], x["volume_drift"],
                         x["wall_s"], rates))
    out = ["## Pinch-off on the moving mesh\n\nNewtonian bridges (eps = 0.05) run to h_min = "
           "1e-4 or to where they stop. *rates*: `-Oh dh_min/dt` fitted over each half decade "
           f"of h_min from 10^-0.5 down; the similarity laws are {laws['stokes']} (Stokes, "
           f"Papageorgiou 1995) and {laws['viscous_inertial']} (viscous-inertial, Eggers 1993)."
           " *neck*: the fewest axial points with h < 2 h_min once h_min < 0.1.\n",
           _table(["scene", "grid", "mesh", "status", "h_min reached", "t final", "steps",
                   "neck", "volume drift", "wall s", "rates"], rows)]
    for x in n["scenes"].get("Oh=0.1", []):
        if "inertial" in x:
            ex = ", ".join(f"{_fmt(e['exponent'])} at {_fmt(e['h_min'])}" for e in x["inertial"])
            pre = ", ".join(_fmt(e["prefactor"]) for e in x["inertial"])
            out.append(f"\nOh = 0.1, {x['grid']}: local exponent d ln h_min / d ln tau "
                       f"{ex}; prefactor h_min / tau^(2/3) {pre} (inviscid: 2/3 and 0.717).\n")
    if "js" in p:
        rows = [(x["a"], x["grid"], x["mesh"], x["status"], P(x["t_final"]),
                 x["h_min_reached"], x["largest_polymer_stress"], x["wall_s"]) for x in p["js"]]
        out += ["\nJohnson-Segalman threads of Figs. 6-7 (G = 0.0119, Oh = 0.79, lam = inf):\n",
                _table(["a", "grid", "mesh", "status", "t final", "h_min reached",
                        "largest polymer stress", "wall s"], rows)]
    if "fig3" in p:
        rows = [(x["mesh"], x["grid"], x["status"], P(x["plateau"], 7), x["steps"],
                 x["wall_s"]) for x in p["fig3"]]
        out += ["\nThe Fig. 3 scene on both meshes:\n",
                _table(["mesh", "grid", "status", "plateau h_min", "steps", "wall s"], rows)]
    if "mixed" in p:
        rows = [(x["scene"], x["mesh"], x["grid"], x["dt"], x["status"], P(x["t_final"]),
                 x["h_min_smallest"], x["energy_drift_max"], x["wall_s"]) for x in p["mixed"]]
        out += ["\nMethod II on both meshes (E = kinetic + elastic + surface energy: at Oh = 0 "
                "its change is the discretisation's drift, at Oh > 0 mostly dissipation):\n",
                _table(["scene", "mesh", "grid", "dt", "status", "t final", "smallest h_min",
                        "largest |E - E(0)|", "wall s"], rows)]
    out.append(_source("pinch", None, p))
    return out


def _thinning(p):
    sc = p["scene"]
    rows = []
    for part in ("forms", "upwind", "resolution", "mesh", "fene", "deborah", "slender"):
        for x in p.get(part, []):
            rows.append((x["label"], x["grid"], x["polymer_field"], x.get("mesh", ""),
                         x["status"], P(x["t_final"]), x["h_min_reached"],
                         P(x["decades_below_onset"], 2) if "decades_below_onset" in x else "",
                         P(x["rate_over_entov_hinch"], 4) if "rate_over_entov_hinch" in x
                         else "", P(x["tension_mid"], 3) if "tension_mid" in x else "",
                         x["steps"], x["wall_s"]))
    return [f"## The elasto-capillary thread\n\nOldroyd-B with G = {sc['G']}, lam = "
            f"{sc['lam']}, eta_s = {sc['eta_s']}, eps = {sc['eps']} (De = 60, total Oh 3.16, "
            "solvent fraction 0.25: Turkoz et al. 2018) and the same scene with FENE-P "
            "(L^2 = 100) and lower Deborah numbers, each run to h_min = 1e-4 or where it stops. "
            "*decades*: log10 of the onset's h_min over the smallest; *rate*: the fit of "
            "ln h_min from the onset (the local rate below 1.1 / (3 lam) from then on) to "
            "three times the final h_min, times 3 lam (1: Entov & Hinch 1997); *tension*: "
            "G (A_zz - A_rr) h mid-thread at the end (1 in Entov & Hinch's balance). Grids "
            "are n_eta x n_xi, 1D rows the slender-jet level.\n",
            _table(["run", "grid", "polymer field", "mesh", "status", "t final",
                    "h_min reached", "decades", "rate", "tension", "steps", "wall s"], rows),
            _source("thinning", None, p)]


def _ladder(p):
    out = ["## The fidelity ladder\n\nThe same scenes at the filament ODE (0D, "
           "`jaxvisco.rheometry.caber` from the neck), the slender-jet level (1D, "
           "`jv.collapse_slender`) and method I (2D). *first*: wall time of the first call of "
           "its structure in the benchmark's process (with compilation, unless an earlier "
           "scene of the same structure compiled it); *compiled*: a second call.\n"]
    if "fig3" in p:
        f = p["fig3"]
        rows = [(x["level"], x["grid"], x["status"], P(x["plateau"]), P(x["plateau_error"], 3),
                 x["t_h03"], x["wall_first_s"], x["wall_compiled_s"]) for x in f["rows"]]
        out += [f"\nFig. 3 (Oldroyd-B, lam = inf): the plateau against the elastic "
                f"equilibrium's {f['reference_plateau']}:\n",
                _table(["level", "grid", "status", "plateau", "error", "t(h_min = 0.3)",
                        "first s", "compiled s"], rows)]
    for key, rows_in in p.get("newtonian", {}).items():
        rows = [(x["level"], x["grid"], x["status"], x["h_min_final"], P(x["pinch_time"]),
                 x["pinch_time_error"], x.get("rate_1e-4_1e-3"), x.get("rate_1e-6_1e-5"),
                 x["wall_first_s"], x["wall_compiled_s"]) for x in rows_in]
        out += [f"\nNewtonian bridge, {key} (the pinch time against 2D on 401 x 9; "
                "`-Oh dh_min/dt` over two decades of h_min):\n",
                _table(["level", "grid", "status", "h_min reached", "pinch time", "error",
                        "rate 1e-4..1e-3", "rate 1e-6..1e-5", "first s", "compiled s"], rows)]
    if "thinning" in p:
        th = p["thinning"]
        head = ["level", "grid", "status", "t final", "h_min reached", "rate 1e-3..1e-2"]
        head += [f"error t={t:g}" for t in th["times"]] + ["first s", "compiled s"]
        rows = [(x["level"], x["grid"], x["status"], P(x["t_final"]), x["h_min_final"],
                 x["rate_1e-3_1e-2"], *[x["relative_error_at"][f"{t:g}"] for t in th["times"]],
                 x["wall_first_s"], x["wall_compiled_s"]) for x in th["rows"]]
        out += ["\nThe elasto-capillary thread (De = 60): h_min relative to 2D on 401 x 9 at "
                "the times given; the rate times 3 lam:\n", _table(head, rows)]
    if "js" in p:
        js = p["js"]
        head = ["level", "grid", "status", "t final", "h_min final"]
        head += [f"error t={t:g}" for t in js["times"]] + ["first s", "compiled s"]
        rows = [(x["level"], x["grid"], x["status"], P(x["t_final"]), x["h_min_final"],
                 *[x["relative_error_at"][f"{t:g}"] for t in js["times"]],
                 x["wall_first_s"], x["wall_compiled_s"]) for x in js["rows"]]
        out += ["\nThe Johnson-Segalman thread of Figs. 6-7 (a = 0.9, lam = inf): h_min "
                "relative to 2D on 401 x 9:\n", _table(head, rows)]
    if "batch" in p:
        b = p["batch"]
        out.append(f"\n{b['n']} 1D runs as one `jax.vmap`-ed program: "
                   f"{_fmt(b['batch_compiled_s'])} s compiled against "
                   f"{_fmt(b['sequential_compiled_s'])} s one by one (ratio "
                   f"{_fmt(b['ratio_batch_over_sequential'])}; the same results to "
                   f"{_fmt(b['max_difference'])}; all Newton solves converged: "
                   f"{_fmt(b['all_converged'])}).\n")
    out.append(_source("ladder", None, p))
    return out


def _thinning_fit(p):
    out = ["## Material parameters from a thinning thread\n\n`Experiment(\"thinning\", ...)` "
           "fitted through each level of the ladder. The data: h_min of the De = 60 "
           "thread by method I"]
    if "data" in p:
        d = p["data"]
        out[0] += (f" on 9 x 201 (moving mesh) at {len(d['t'])} times from {_fmt(d['t'][0])} to "
                   f"{_fmt(d['t'][-1])}, h_min {_fmt(d['h_min_201'][0])} to "
                   f"{_fmt(d['h_min_201'][-1])}; against 9 x 401 its largest relative "
                   f"difference is {_fmt(d['grid_difference'])}; with 1% Gaussian noise")
    t = p.get("truth", {})
    out[0] += (". Truth " + ", ".join(f"{k} = {_fmt(v)}" for k, v in t.items()) + ", started "
               "20% off. *error/se*: the error in standard errors; *first*: the fit with "
               "compilation; *compiled*: a second fit from the same start.\n")
    names = list(t)
    if "fits" in p:
        rows = [(x["level"], x["points"], x["t_max"],
                 *[f"{_fmt(x['values'][n], 4)} ± {_fmt(x['stderr'][n], 2)}" for n in names],
                 *[P(x["error_percent"][n], 3) for n in names],
                 *[P(x["error_in_stderr"][n], 2) for n in names], x.get("rtol", 1e-10),
                 x["steps"], x["wall_first_s"], x["wall_compiled_s"]) for x in p["fits"]]
        out.append(_table(["level", "points", "t max", *names, *[f"{n} error %" for n in names],
                           *[f"{n} error/se" for n in names], "LM tolerance", "LM steps",
                           "first s", "compiled s"], rows))
    if "fast" in p:
        out.append("\nThe 1D fit's cost against its knobs, on the same data and machine "
                   "(*tolerance*: LM's rtol = atol, in the parameters' logarithms; the "
                   "standard errors are about 1e-2 of the values):\n")
        rows = []
        for x in p["fast"]:
            r = x["resolution"]
            rows.append((f"{r['n_xi']} {r.get('mesh', 'fixed')}", _fmt(r["dt"]), x["rtol"],
                         *[P(x["error_percent"][n], 3) for n in names], x["steps"],
                         x["wall_first_s"], x["wall_compiled_s"], x["wall_per_step_s"]))
        out.append(_table(["points, mesh", "dt", "tolerance",
                           *[f"{n} error %" for n in names], "LM steps", "first s",
                           "compiled s", "s per step"], rows))
    if "window" in p:
        w = p["window"]
        out.append(f"\nThe classical window line fit of the same data: lambda_E = "
                   f"{_fmt(w['lambda_E'], 4)} ± {_fmt(w['stderr'], 2)} "
                   f"({_fmt(w['error_percent'], 3)}% from lam) over t in "
                   f"[{_fmt(w['window'][0])}, {_fmt(w['window'][1])}] ({w['rule']}).\n")
    if "elastic" in p:
        x = p["elastic"]
        out.append(f"\nAn elastic bridge (lam = inf, the Fig. 3 scene, method I 9 x 201 to t = "
                   f"{_fmt(x['t_max'])}, plateau h_min {_fmt(x['plateau_data'], 4)}, 1% noise) "
                   f"fitted through the 1D level: "
                   + ", ".join(f"{n} = {_fmt(x['values'][n], 4)} ± {_fmt(x['stderr'][n], 2)} "
                               f"({_fmt(x['error_percent'][n], 3)}%)" for n in x["values"])
                   + f"; {x['steps']} LM steps, {_fmt(x['wall_compiled_s'])} s compiled.\n")
    out.append(_source("thinning_fit", None, p))
    return out


def _sweep(p):
    out = [f"## A regime map by `jaxvisco sweep`\n\nThe Fig. 3 bridge (method I, {p['grid']}, "
           "lam = inf, to a plateau or t = 400) over G and Oh on two local workers; the "
           "plateau beside the elastic equilibrium's h_min at the same G (11 x 301, continued "
           f"from G = 100; its status: {p['map']['equilibrium_status']}).\n"]
    rows = [(P(x["G"], 3), x["Oh"], x["status"], P(x["t_final"], 4), P(x["h_min_final"], 4),
             P(x["equilibrium"], 4), P(x["plateau_minus_equilibrium"], 2), x["wall_s"])
            for x in p["map"]["rows"]]
    out.append(_table(["G", "Oh", "status", "t final", "h_min final", "equilibrium",
                       "plateau - equilibrium", "wall s"], rows))
    out.append(f"\n{len(rows)} points in {_fmt(p['map']['wall_s'])} s.\n")
    if "compile" in p:
        c = p["compile"]
        out.append(f"\nThe {c['points']} points at Oh = 0.79: one sweep on one worker "
                   f"{_fmt(c['sweep_one_worker_s'])} s against {c['points']} separate "
                   f"`jaxvisco collapse` calls sharing one compilation cache "
                   f"{_fmt(c['separate_calls_s'])} s (ratio "
                   f"{_fmt(c['ratio_sweep_over_separate'])}).\n")
    if "beads" in p:
        out += _bead_map(p["beads"])
    if "beads_thinning" in p:
        out += _bead_map(p["beads_thinning"])
    if "bead_check" in p:
        c = p["bead_check"]
        runs = "; ".join(f"{r['n_xi']} points, dt {_fmt(r['dt'])}: t = {_fmt(r['t_break'], 4)}, "
                         f"ratio {_fmt(r['bead_ratio_at_break'])}" for r in c["runs"])
        out.append(f"\nOne of the thinning mesh's beads at large Oh (De = {_fmt(c['lam'])}, "
                   f"Oh = {_fmt(c['Oh'])}) under refinement: the time at which h_min reaches "
                   f"{_fmt(c['h_break'])} and the bead's radius over its col then ({runs}).\n")
    if "batch" in p:
        b = p["batch"]
        out.append(f"\n{b['points']} of these points on one worker: one `jax.vmap` batch of "
                   f"{b['points']} {_fmt(b['batch_16_s'])} s against batches of 1 (one "
                   f"compiled program, the points one after another) {_fmt(b['batch_1_s'])} s "
                   f"(ratio {_fmt(b['ratio_batch16_over_batch1'])}); the largest difference "
                   f"of their h_min at the recorded times {_fmt(b['max_h_min_difference'], 2)}.\n")
    out.append(_source("sweep", None, p))
    return out


def _bead_map(b):
    """The 1D bead map as a matrix: De down, Oh across, each cell the most beads of the run
    and its status's initial."""
    lams = sorted({r["lam"] for r in b["rows"]})
    ohs = sorted({r["Oh"] for r in b["rows"]})
    cell = {(r["lam"], r["Oh"]): f"{r['beads_max']}{r['status'][0]}" for r in b["rows"]}
    rows = [(P(lam, 3), *[cell.get((lam, oh), "") for oh in ohs]) for lam in lams]
    counts = ", ".join(f"{k} {v}" for k, v in sorted(b["statuses"].items()))
    mesh = b.get("mesh", "fixed")
    where = "" if mesh == "fixed" else f" on the {mesh} mesh"
    why = ", where the fixed mesh no longer resolves the neck" if mesh == "fixed" else ""
    return [f"\n### Bead formation at the slender-jet level{where}\n\n`examples/beads.toml`"
            + ("" if mesh == "fixed" else f' with `mesh = "{mesh}"`') + ": "
            f"Oldroyd-B with G = {b['G']} (the elasto-capillary scene's modulus), {b['grid']}, "
            f"fixed steps dt = {b['dt']} to t = {b['t_end']}, over the Deborah number lam "
            f"(rows) and the solvent Ohnesorge number (columns): each cell is the most beads "
            f"on the half period that lasted two stored profiles (a resolved local maximum of h "
            f"at least twice its thread's radius, the main drop left out) and the status's "
            f"initial (completed; breakup: h_min reached h-break; failed: a Newton step "
            f"failed{why}). {b['points']} points "
            f"in {_fmt(b['wall_s'])} s on {b['workers']} workers; {counts}; "
            f"{b['with_beads']} with a bead.\n",
            _table(["De \\ Oh"] + [_fmt(oh, 2) for oh in ohs], rows)]


def _solver(s):
    rows = [(r["grid"], r["block"], r["factor_s"], r.get("factor_two_ended_s"),
             r.get("lapack_band_factor_s"), r["solve_s"], r["backward_error"])
            for r in s["records"]]
    return ["## The block-banded LU\n", _table(
        ["grid", "block", "factor s (scan)", "two-ended s", "LAPACK dgbtrf s", "solve s",
         "backward error"], rows), _source("solver_core", None, s)]


def _fitting(ft, rh):
    rows = [(k, v["first_fit_s"], v["second_fit_s"], v["steps"], v["chi2_red"],
             v["max_error_in_stderr"]) for k, v in ft["cases"].items()]
    trade = [(k, v["steps"], v["run_s"], v["compile_s"], v["max_error_A"])
             for k, v in rh["solver_trade"].items()]
    return ["## Fits\n\nEach case on synthetic data with noise; the largest distance of a "
            "parameter from its generating value, in standard errors.\n",
            _table(["case", "first fit s (compiling)", "second fit s", "steps", "chi2_red",
                    "max error / stderr"], rows), _source("fitting", None, ft),
            "\n## Rheometry: solver and tolerance\n\nGiesekus start-up of shear.\n",
            _table(["solver", "steps", "run s", "compile s", "max error of A"], trade),
            _source("rheometry", None, rh)]


def _readme(b):
    rows = [(f"`{x['file']}`:{x['line']}", x["lang"], x["command"], x["wall_s"],
             "ok" if x["returncode"] == 0 else f"exit {x['returncode']}") for x in b["blocks"]]
    return ["## The documented commands\n\nEvery code block of the README and these pages, "
            "run as written from a fresh folder (`python benchmarks/readme.py`), one after "
            "the other in one environment (JAX's compilation cache off).\n",
            _table(["block", "language", "what", "wall s", "result"], rows),
            _source("readme", None, b)]


def _mutations(b):
    rows = [(x["mutation"], f"`{x['file']}`", x["status"],
             (x["caught_by"] or "").replace("FAILED ", "").split(" - ")[0], x["wall_s"])
            for x in b["mutations"]]
    return ["## Mutations of physics lines\n\nEach line changed by hand, one at a time, "
            "against the default tests of its part (`python benchmarks/mutations.py`): "
            "*killed* when a test fails.\n",
            _table(["mutation", "file", "status", "the first test that failed", "wall s"],
                   rows), _source("mutations", None, b)]


def render() -> str:
    e, m, q = _load("eulerian"), _load("mixed"), _load("equilibrium")
    parts = ["# Performance and accuracy\n\nGenerated by `python docs/make_performance.py` "
             "from `benchmarks/results/*.json`: every number here is a committed benchmark "
             "result. Timings compare as ratios within one JSON (one machine, one run); this "
             "machine's timings spread by 15-20% between runs.\n"]
    b = _load("readme")
    if b:
        parts += _readme(b)
    parts += _main_job(e) + _linear(e) + _paper_fig3(e) + _steps(e, m) + _orders(e, m, q)
    parts += _models(e) + _equilibrium(q, _load("fig5")) + _methods(m, _load("rest_state"))
    pinch = _load("pinch")
    if pinch:
        parts += _pinch(pinch)
    thinning = _load("thinning")
    if thinning:
        parts += _thinning(thinning)
    ladder = _load("ladder")
    if ladder:
        parts += _ladder(ladder)
    tf = _load("thinning_fit")
    if tf:
        parts += _thinning_fit(tf)
    sw = _load("sweep")
    if sw:
        parts += _sweep(sw)
    parts += _solver(_load("solver_core")) + _fitting(_load("fitting"), _load("rheometry"))
    mut = _load("mutations")
    if mut:
        parts += _mutations(mut)
    return "\n".join(parts).rstrip() + "\n"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    text = render()
    if ap.parse_args().check:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE} is not what the JSON gives: run python docs/make_performance.py",
                  file=sys.stderr)
            sys.exit(1)
    else:
        PAGE.write_text(text)
        print(PAGE)
