"""Defaults a user can trust (issue 29): the default step control follows a small
perturbation, a resumed adaptive run repeats the uninterrupted one, mode names in fits, and
every thread model of the command line."""

import json

import numpy as np
import pytest
from helpers import linear_growth_rate, sigint_after_rows

import jaxvisco as jv
from jaxvisco.cli._main import main as cli
from jaxvisco.solver import _bdf
from jaxvisco.thread import _threadrun

# ------------------------------------------------------------ step control, linear regime

# the scene (there on 61 x 9) with the CLI's default steps (rtol 1e-4 from dt = 0.05)
LINEAR = dict(eps=1e-4, n_xi=41, n_eta=9, dt=0.05, t_end=24.0, steady_speed=1e-5,
              output_dt=0.5)


def _rate(run, lo=12.0, hi=24.0):
    """The growth rate of 1 - h_min over [lo, hi], fitted on the output rows."""
    O = run.output
    t, a = O["t"], 1 - O["h_min"]
    m = (t >= lo) & (t <= hi)
    assert m.sum() >= 20  # output every 0.5: 25 rows in the window
    return np.polyfit(t[m], np.log(a[m]), 1)[0]


def test_default_steps_give_the_newtonian_growth_rate():
    """Newtonian thread, k = 1/2, Oh = 0.79: omega = 0.129127 (Rayleigh-Chandrasekhar
    determinant, tests/helpers.py). The old default (error relative to |u| ~ 1, atol 1e-6
    on velocities of 1e-5) gave 2.2% low on 41 x 9 (2.2% on 61 x 9 fitted on these output
    rows, 0.96% on the history rows as the issue reports); the deviation scale gives 1.2e-4
    (1.4e-4 on 61 x 9; measured). Bound 1e-3: the issue's target; fixed dt = 0.1 gives 1.2e-4
    (BDF2 and FD4 at 41 x 9)."""
    run = jv.collapse(jv.Newtonian(0.79), rtol=1e-4, **LINEAR)
    assert run.status == "completed"
    ref = linear_growth_rate(0.5, 0.79)
    assert abs(ref - 0.129127) < 1e-6
    assert abs(_rate(run) / ref - 1) < 1e-3


def test_default_steps_give_the_elastic_growth_rate():
    """Oldroyd-B lam = inf, G = 0.0119 (the Fig. 3 material) at eps = 1e-4. Over
    t = 12..24 the fitted rate is 1.4% above the Kelvin-Voigt 0.11860 even with fixed
    dt = 0.05 (a slower mode has not died out yet: over 6..24 it is 2.1%, over 18..24
    0.96%, on 61 x 9), so the reference is a fixed-step run at dt = 0.1 (its BDF2 error
    (omega dt)^2/3 = 5e-5). The old default was 1.9% off it on 41 x 9 (1.9% on 61 x 9,
    benchmarks/results/eulerian.json part linear); the deviation scale 4.6e-4 (5.0e-4 on
    61 x 9; measured). Bound 1e-3, the issue's target."""
    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    fixed = jv.collapse(mat, rtol=None, **{**LINEAR, "dt": 0.1})
    run = jv.collapse(mat, rtol=1e-4, **LINEAR)
    assert run.status == fixed.status == "completed"
    assert abs(linear_growth_rate(0.5, 0.79, 0.0119) - 0.11860) < 1e-5
    assert abs(_rate(run) / _rate(fixed) - 1) < 1e-3
    # dense output from the interpolant, not forced steps: fewer steps than output rows
    # early on, and the output rows at exactly the multiples of 0.5
    np.testing.assert_allclose(run.output["t"], 0.5 * np.arange(49), atol=1e-12)
    assert not np.isin(run.history["t"][1:], run.output["t"]).all()


def test_output_rows_are_the_bdf2_interpolant():
    """The output's state between steps is the polynomial through the last three accepted
    states: exact for a quadratic in t on uneven nodes (round-off), and at a step time the
    step's own state."""
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.1, 0.5, 3))
    c = rng.standard_normal((3, 4, 5))
    f = lambda t: c[0] + c[1] * t + c[2] * t**2  # noqa: E731
    states = np.stack([f(t) for t in times])
    for t in (times[1] + 0.3 * (times[2] - times[1]), times[2] + 0.2):
        np.testing.assert_allclose(_bdf.interpolate(times, states, t), f(t),
                                   rtol=0, atol=1e-13)
    on = jv.collapse(jv.OldroydB(0.1, float("inf"), 0.79), eps=0.05, n_xi=21, n_eta=7,
                     t_end=1.0, rtol=None, dt=0.5, output_dt=0.5)  # robustness' SHORT run
    np.testing.assert_allclose(on.output["t"], on.history["t"], atol=1e-12)
    np.testing.assert_allclose(on.output["h_min"], on.history["h_min"], rtol=0, atol=1e-12)


# --------------------------------------------------------------------- resumes, adaptive


# the scene and steps of test_robustness's adaptive resume (one compiled step for both)
ADAPTIVE = ["--model", "oldroyd-b", "--G", "0.1", "--nxi", "21", "--neta", "7",
            "--t-end", "40", "--checkpoint-steps", "10", "--checkpoint-every", "1000"]


def test_sigint_and_resume_repeat_the_adaptive_run(tmp_path, capsys):
    """The issue's case on a smaller scene: SIGINT in the default (adaptive) run, then
    --resume, against the uninterrupted run: the same times (exactly)
    and the same states to 1e-10 (the checkpoint holds the controller, the predictor's
    states and the held Jacobian factors' origin, so the steps are the same bits)."""
    full = tmp_path / "full"
    assert cli(["collapse", *ADAPTIVE, "--out", str(full)]) == 0
    capsys.readouterr()
    out = tmp_path / "run"
    with sigint_after_rows(out / "history.csv", 40):
        rc = cli(["collapse", *ADAPTIVE, "--out", str(out)])
    assert rc == 130
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    assert cli(["collapse", "--resume", str(out)]) == 0
    a = np.loadtxt(full / "history.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    assert a.shape == b.shape and len(a) > 60
    np.testing.assert_array_equal(b[:, 0], a[:, 0])
    np.testing.assert_allclose(b[:, 1:11], a[:, 1:11], rtol=1e-10, atol=1e-12)
    ua = np.load(full / "checkpoint.npz")["u"]
    ub = np.load(out / "checkpoint.npz")["u"]
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-10)


def test_checkpoint_holds_the_step_controller(tmp_path):
    """What a resume needs, saved: the last three accepted states and times, the next step,
    the deviation scale and the held factors' origin (read back unchanged)."""
    ck = tmp_path / "ck.npz"
    jv.collapse(jv.OldroydB(0.1, float("inf"), 0.79), eps=0.05, n_xi=21, n_eta=7, dt=0.05,
                rtol=1e-4, t_end=3.0, checkpoint=ck)
    data = _threadrun.read_checkpoint(ck)
    st = _bdf.Stepper.from_arrays(data)
    assert st is not None and len(st.times) == 3 and st.times[-1] == pytest.approx(3.0)
    np.testing.assert_array_equal(st.states[-1], data["u"])
    assert st.deviation is not None and np.all(st.deviation >= 0)
    assert np.isfinite(st.fac_coef) and st.fac_at is not None
    again = _bdf.Stepper.from_arrays(st.arrays())
    for k in _bdf.Stepper.FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(again, k)), np.asarray(getattr(st, k)))


# ---------------------------------------------------------------- mode names in the fit


def _saos(path, G, lam, omegas, noise, seed):
    from jaxvisco import rheometry as rh

    r = rh.saos(jv.maxwell_modes(G, lam), omegas)
    rng = np.random.default_rng(seed)
    gp = np.asarray(r.g_storage) * (1 + noise * rng.standard_normal(omegas.size))
    gpp = np.asarray(r.g_loss) * (1 + noise * rng.standard_normal(omegas.size))
    rows = np.column_stack([omegas, gp, gpp])
    path.write_text("omega,g_storage,g_loss\n" + "\n".join(
        ",".join(f"{v:.17g}" for v in row) for row in rows) + "\n")
    return path


@pytest.fixture(scope="module")
def saos_two_modes(tmp_path_factory):
    return _saos(tmp_path_factory.mktemp("saos") / "saos.csv", [1e3, 1e2], [0.01, 0.3],
                 np.geomspace(0.3, 3e3, 25), 0.01, 7)


def _fit(argv, tmp_path, capsys):
    out = tmp_path / "fit.json"
    rc = cli(["fit", *argv, "--json", str(out), "--plot", str(tmp_path / "fit.png")])
    printed = capsys.readouterr()
    assert rc == 0, printed
    return json.loads(out.read_text())


def test_mode_names_in_fit(saos_two_modes, tmp_path, capsys):
    """The names the JSON uses (G_k, lam_k) are accepted by --fit, and the fit recovers
    the spectrum within 3 standard errors (1% noise)."""
    s = _fit(["--data", f"{saos_two_modes}:saos", "--model", "maxwell", "--modes", "2",
              "--fit", "G_1,G_2,lam_1,lam_2"], tmp_path, capsys)
    p = s["parameters"]
    for name, value in dict(G_1=1e3, lam_1=0.01, G_2=1e2, lam_2=0.3).items():
        assert abs(p[name]["value"] - value) < 3 * p[name]["stderr"], (name, p[name])


def test_mode_names_in_fixed_and_init(saos_two_modes, tmp_path, capsys):
    """Times fixed on the true grid leave the moduli (a linear problem) within 3 standard
    errors; a --fit naming one modulus holds the rest at their starts or --init values."""
    s = _fit(["--data", f"{saos_two_modes}:saos", "--model", "maxwell", "--modes", "2",
              "--fit", "G", "--fixed", "lam_1=0.01,lam_2=0.3"], tmp_path, capsys)
    p = s["parameters"]
    assert set(p) == {"G_1", "G_2"} and s["fixed"] == {"lam_1": 0.01, "lam_2": 0.3}
    for name, value in dict(G_1=1e3, G_2=1e2).items():
        assert abs(p[name]["value"] - value) < 3 * p[name]["stderr"], (name, p[name])
    s = _fit(["--data", f"{saos_two_modes}:saos", "--model", "maxwell", "--modes", "2",
              "--fit", "G_2,lam_1,lam_2", "--init", "lam_1=0.02", "--fixed", "G_1=1000"],
             tmp_path, capsys)
    assert set(s["parameters"]) == {"G_2", "lam_1", "lam_2"}
    assert abs(s["parameters"]["lam_1"]["value"] - 0.01) < 3 * s["parameters"]["lam_1"][
        "stderr"]


@pytest.mark.parametrize("argv, fragment", [
    (["--modes", "2", "--fit", "G_3"], "G_3"),
    (["--modes", "auto", "--fixed", "lam_1=0.1"], "--modes auto"),
    (["--modes", "2", "--fit", "G_1", "--fixed", "G_1=5"], "both fitted and fixed"),
])
def test_mode_names_refused_clearly(saos_two_modes, argv, fragment, capsys):
    rc = cli(["fit", "--data", f"{saos_two_modes}:saos", "--model", "maxwell", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1, err


# ------------------------------------------------------------- every thread model, CLI

# test_robustness's SHORT run: the Oldroyd-B reference shares its compiled step
TINY = ["--nxi", "21", "--neta", "7", "--rtol", "off", "--dt", "0.5", "--t-end", "1",
        "--Oh", "0.79", "--G", "0.1"]


def _thread(tmp_path, name, argv):
    out = tmp_path / name
    assert cli(["collapse", *TINY, *argv, "--out", str(out)]) == 0
    return np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)


def _material(argv):
    from jaxvisco.cli._main import _thread_material, build_parser

    return _thread_material(build_parser().parse_args(["collapse", *argv]))


def test_cli_builds_each_thread_model():
    """Each --model and its flags build the material of the core they name."""
    m = _material(["--model", "ptt-linear", "--G", "0.2", "--lam", "3", "--epsilon", "0.25",
                   "--xi", "0.1", "--Oh", "0.5"])
    assert isinstance(m, jv.PTT) and m.kind == "linear"
    assert [float(v) for v in (m.G, m.lam, m.epsilon, m.xi, m.eta_s)] == [0.2, 3, 0.25, 0.1,
                                                                          0.5]
    m = _material(["--model", "rolie-poly", "--lam", "4", "--tau-R", "0.5", "--beta", "1"])
    assert isinstance(m, jv.RoliePoly) and (float(m.tau_R), float(m.beta)) == (0.5, 1.0)
    assert isinstance(_material(["--model", "oldroyd-a", "--lam", "2"]), jv.OldroydA)
    m = _material(["--model", "mooney-rivlin", "--G", "0.2", "--C2", "0.1"])
    # small-strain modulus 2 (C1 + C2) = G
    assert 2 * float(m.energy_law.C1 + m.energy_law.C2) == pytest.approx(0.2, rel=1e-15)
    m = _material(["--model", "gent", "--L", "4"])
    assert isinstance(m.energy_law, jv.Gent) and float(m.lam) == float("inf")


def test_cli_neo_hookean_thread_is_oldroyd_b_at_lam_inf(tmp_path):
    """W = G/2 (I1 - 3) with a = 1 is Oldroyd-B at lam = inf (eq. W_Hooke): the same run
    (Newton's 1e-10 on fixed steps)."""
    nh = _thread(tmp_path, "nh", ["--model", "neo-hookean"])
    ob = _thread(tmp_path, "ob", ["--model", "oldroyd-b", "--lam", "inf"])
    np.testing.assert_allclose(nh[:, 1:11], ob[:, 1:11], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name, argv", [
    ("ptt", ["--model", "ptt-linear", "--lam", "5", "--epsilon", "0.5"]),
    ("rolie-poly", ["--model", "rolie-poly", "--lam", "5", "--tau-R", "0.5"]),
    ("oldroyd-a", ["--model", "oldroyd-a", "--lam", "5"]),
    ("gent", ["--model", "gent", "--L", "3"]),
])
def test_cli_thread_run_of_each_model_family(tmp_path, name, argv):
    """A thread run per new family: volume kept (FD4 quadrature of a conserved volume:
    1e-6 here) and the free energy never rising (eq. energy balance: every dissipation
    >= 0; the driver's own monitor allows 1e-3 of E(0) per unit time, this test none
    beyond round-off)."""
    H = _thread(tmp_path, name, argv)
    assert np.all(np.isfinite(H)) and len(H) == 3
    assert abs(H[-1, 4] / H[0, 4] - 1) < 1e-6
    E = H[:, 5] + H[:, 6] + H[:, 7]
    assert np.all(np.diff(E) <= 1e-12 * E[0])


@pytest.mark.slow
def test_cli_ptt_and_mooney_rivlin_limits(tmp_path):
    """PTT at epsilon = 0, xi = 0 is Oldroyd-B (Y = 1, a = 1); Mooney-Rivlin at C2 = 0 is
    neo-Hookean: the same runs to Newton's tolerance."""
    ptt = _thread(tmp_path, "ptt", ["--model", "ptt", "--lam", "5", "--epsilon", "0"])
    ob = _thread(tmp_path, "ob", ["--model", "oldroyd-b", "--lam", "5"])
    np.testing.assert_allclose(ptt[:, 1:11], ob[:, 1:11], rtol=1e-9, atol=1e-12)
    mr = _thread(tmp_path, "mr", ["--model", "mooney-rivlin", "--C2", "0"])
    nh = _thread(tmp_path, "nh", ["--model", "neo-hookean"])
    np.testing.assert_allclose(mr[:, 1:11], nh[:, 1:11], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("argv, fragment", [
    (["--model", "neo-hookean", "--lam", "5"], "--lam does not apply"),
    (["--model", "ptt"], "finite --lam"),
    (["--model", "rolie-poly", "--lam", "1", "--tau-R", "2"], "--tau-R"),
    (["--model", "oldroyd-b", "--epsilon", "0.1"], "--epsilon does not apply"),
    (["--model", "mooney-rivlin", "--C2", "0.7"], "--C2"),
    (["--modes", "0.1:1", "--G", "0.2"], "not with --G"),
    (["--modes", "0.1:1", "--method", "mixed"], "--method eulerian"),
    (["--modes", "0.1"], "expected G:lam"),
    (["--model", "giesekus", "--modes", "0.1:1"], "--model oldroyd-b"),
])
def test_cli_thread_models_refused_clearly(tmp_path, argv, fragment, capsys):
    rc = cli(["collapse", *argv, "--nxi", "21", "--neta", "5", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1, err


# ------------------------------------------------------------ multi-mode threads (method I)

SPECTRUM = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.5, t_end=1.0, rtol=None)


def test_two_modes_of_one_time_are_one_mode():
    """Modes of one relaxation time with moduli 0.3 G and 0.7 G carry the same A as a single
    mode of modulus G (the same equation), and their stresses add to G (A - I): the same
    run as OldroydB(G, lam), to Newton's 1e-10 on fixed steps."""
    G, lam, Oh = 0.1, 5.0, 0.79
    one = jv.collapse(jv.OldroydB(G, lam, Oh), **SPECTRUM)
    two = jv.collapse(jv.MultiMode([jv.OldroydB(0.3 * G, lam), jv.OldroydB(0.7 * G, lam)],
                                   eta_s=Oh), **SPECTRUM)
    assert two.scene.n_polymer == 8 and one.scene.n_polymer == 4
    np.testing.assert_allclose(two.history["h_min"], one.history["h_min"], rtol=1e-10)
    for k in ("elastic", "polymer_dissipation", "kinetic"):
        np.testing.assert_allclose(two.history[k], one.history[k], rtol=1e-8, atol=1e-14)
    A = two.state().A
    assert A.shape == (21, 7, 2, 4)
    np.testing.assert_allclose(A[:, :, 0], A[:, :, 1], atol=1e-12)


def test_mode_order_does_not_matter():
    """Two modes of different times, listed in either order: the same run (each mode relaxes
    with its own time and slip), and different from one mode (they are not equivalent)."""
    a, b = jv.OldroydB(0.05, 2.0), jv.JohnsonSegalman(0.05, 20.0, 0.8)
    ab = jv.collapse(jv.MultiMode([a, b], eta_s=0.79), **SPECTRUM)
    ba = jv.collapse(jv.MultiMode([b, a], eta_s=0.79), **SPECTRUM)
    np.testing.assert_allclose(ab.history["h_min"], ba.history["h_min"], rtol=1e-10)
    A, B = ab.state().A, ba.state().A
    np.testing.assert_allclose(A[:, :, 0], B[:, :, 1], atol=1e-10)
    assert np.max(np.abs(A[:, :, 0] - A[:, :, 1])) > 1e-6


def test_cli_runs_a_spectrum(tmp_path):
    """``--modes G:lam,...``: volume kept and the free energy never rising (as for the
    single-mode families above)."""
    out = tmp_path / "modes"
    base = [a for a in TINY if a not in ("--G", "0.1")]
    assert cli(["collapse", *base, "--modes", "0.05:2,0.05:inf", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["modes"] == "0.05:2,0.05:inf"
    H = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    assert abs(H[-1, 4] / H[0, 4] - 1) < 1e-6
    E = H[:, 5] + H[:, 6] + H[:, 7]
    assert np.all(np.diff(E) <= 1e-12 * E[0])
