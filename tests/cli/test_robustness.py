"""Runs never lose work, resumes never splice, bad input gets one clear line.

One test per defect of the reliability issue: interrupts and kills with exact resumes, run
records that refuse a mismatched resume, output folders that are never silently reused, the
CLI's one-line errors before any compilation (naming the flag as typed), flags that do not
apply, validation that survives ``jit``, fits that cannot report garbage as converged, and
steady/failed statuses that mean what they say."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from helpers import history_rows, sigint_after_rows

import jaxvisco as jv
from jaxvisco.cli._main import main as cli
from jaxvisco.thread import _threadrun

SMALL = ["--model", "oldroyd-b", "--G", "0.1", "--nxi", "21", "--neta", "7"]
# two fixed steps: the CLI runs below share one compiled step with the resume fixture's RUN
SHORT = [*SMALL, "--rtol", "off", "--dt", "0.5", "--t-end", "1"]


def run_cli(argv, capsys):
    """``(exit code, stdout, stderr)`` of the CLI run in this process."""
    try:
        rc = cli(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, *fragments):
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for f in fragments:
        assert f in err, (f, err)


# ------------------------------------------------------------------ bad input, one line


BAD_COLLAPSE = [
    (["--Oh", "-1"], "argument --Oh"),
    (["--lam", "abc"], "argument --lam"),
    (["--G", "nan"], "argument --G"),
    (["--a", "0.5"], "--a does not apply to --model oldroyd-b"),
    (["--model", "newtonian", "--G", "5"], "--G does not apply to --model newtonian"),
    (["--model", "fene-p", "--L", "-10"], "argument --L"),
    (["--model", "giesekus", "--alpha", "2"], "argument --alpha"),
    (["--model", "johnson-segalman", "--a", "1.5"], "argument --a"),
    (["--model", "newtonian", "--polymer-field", "labels"], "--polymer-field"),
    (["--method", "mixed", "--polymer-field", "labels"], "--polymer-field"),
    (["--method", "mixed", "--lam", "5"], "lam = inf"),
    (["--steady-speed", "nan"], "argument --steady-speed"),
    (["--checkpoint-every", "nan"], "argument --checkpoint-every"),
    (["--max-steps", "-5"], "argument --max-steps"),
    (["--rtol", "off", "--dt", "1e-6", "--t-end", "0.3"], "--max-steps 100000"),
    (["--rtol", "1e-4", "--dt-max", "1e-7"], "--max-steps"),
    (["--rtol", "off", "--dt-max", "1"], "--rtol off"),
    (["--rtol", "-1"], "argument --rtol"),
    (["--t-end", "inf"], "argument --t-end"),
    (["--eps", "2"], "--eps must satisfy"),
    (["--nxi", "3"], "argument --nxi"),
    (["--nxi", "100000"], "GB"),
    (["--model", "maxwell"], "argument --model"),
]


@pytest.mark.parametrize("flags,fragment", BAD_COLLAPSE, ids=[" ".join(f) for f, _ in BAD_COLLAPSE])
def test_collapse_refuses_bad_flags_in_one_line_before_compiling(flags, fragment, tmp_path,
                                                                 capsys):
    out = tmp_path / "run"
    t0 = time.perf_counter()
    rc, _, err = run_cli(["collapse", *flags, "--out", str(out)], capsys)
    assert_one_line_error(rc, err, fragment)
    assert time.perf_counter() - t0 < 5  # refused before any compilation
    assert not out.exists() or not any(out.iterdir())  # a refused launch writes nothing


BAD_EQUILIBRIUM = [
    (["--G-start", "nan"], "argument --G-start"),
    (["--G", "-1"], "argument --G"),
    (["--model", "gent", "--C2", "0.2"], "--C2 does not apply"),
    (["--model", "gent", "--L", "1"], "argument --L"),
    (["--nxi", "2"], "argument --nxi"),
    (["--eps", "1.5"], "--eps must satisfy"),
]


@pytest.mark.parametrize("flags,fragment", BAD_EQUILIBRIUM,
                         ids=[" ".join(f) for f, _ in BAD_EQUILIBRIUM])
def test_equilibrium_refuses_bad_flags_in_one_line(flags, fragment, tmp_path, capsys):
    rc, _, err = run_cli(["equilibrium", *flags, "--out", str(tmp_path / "eq")], capsys)
    assert_one_line_error(rc, err, fragment)


@pytest.mark.parametrize("command", ["collapse", "equilibrium"])
def test_output_targets_are_checked_before_computing(command, tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    for target, fragment in ((a_file, "is a file"), (a_file / "below", "is a file"),
                             ("/proc/jaxvisco-no-such-dir", "cannot write")):
        t0 = time.perf_counter()
        rc, _, err = run_cli([command, "--out", str(target)], capsys)
        assert_one_line_error(rc, err, "--out", fragment)
        assert time.perf_counter() - t0 < 5
    assert a_file.read_text() == "keep me"


def test_resume_of_a_damaged_run_is_one_line(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    rc, _, err = run_cli(["collapse", "--resume", str(out)], capsys)
    assert_one_line_error(rc, err, "no checkpoint.npz")
    (out / "arguments.json").write_text('{"model": "oldroyd-b", "G": 0.1')  # truncated
    (out / "checkpoint.npz").write_bytes(b"")
    rc, _, err = run_cli(["collapse", "--resume", str(out)], capsys)
    assert_one_line_error(rc, err, "arguments.json is unreadable")
    args = {"model": "oldroyd-b", "G": 0.1, "lam": "inf", "Oh": 0.79}
    (out / "arguments.json").write_text(json.dumps(args))
    for content in (b"", b"PK\x03\x04 truncated"):
        (out / "checkpoint.npz").write_bytes(content)
        rc, _, err = run_cli(["collapse", "--resume", str(out)], capsys)
        assert_one_line_error(rc, err, "checkpoint", "unreadable")


# ------------------------------------------------------------------ output folders


def test_existing_results_are_never_overwritten_silently(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["collapse", *SHORT, "--out", str(out)]
    assert run_cli(base, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # another scene into the same folder: refused, and the folder is untouched
    rc, _, err = run_cli(["collapse", "--model", "oldroyd-b", "--G", "0.5", "--nxi", "21",
                          "--neta", "7", "--out", str(out)], capsys)
    assert_one_line_error(rc, err, "already holds results", "--overwrite")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # a live lock (this process) stops a second writer; a stale one is taken over
    (out / ".jaxvisco.lock").write_text(str(os.getpid()))
    rc, _, err = run_cli(base + ["--overwrite"], capsys)
    assert_one_line_error(rc, err, f"pid {os.getpid()}")
    (out / ".jaxvisco.lock").write_text("999999999")
    assert run_cli(base + ["--overwrite", "--t-end", "0.5"], capsys)[0] == 0
    assert not (out / ".jaxvisco.lock").exists()
    assert json.loads((out / "summary.json").read_text())["t_end"] == 0.5
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ resume integrity


def test_resume_refuses_another_run_and_takes_only_allowed_changes(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["collapse", *SHORT, "--out", str(out)]
    assert run_cli(base, capsys)[0] == 0
    # a flag that would change the physics is refused, naming it
    rc, _, err = run_cli(["collapse", "--resume", str(out), "--G", "0.5", "--t-end", "2"],
                         capsys)
    assert_one_line_error(rc, err, "--G 0.5 differs")
    rc, _, err = run_cli(["collapse", "--resume", str(out)], capsys)
    assert_one_line_error(rc, err, "already at t = 1", "--t-end")
    # arguments.json edited by hand: the checkpoint's own record still refuses the splice
    saved = json.loads((out / "arguments.json").read_text())
    (out / "arguments.json").write_text(json.dumps({**saved, "G": 0.5}))
    rc, _, err = run_cli(["collapse", "--resume", str(out), "--t-end", "2"], capsys)
    assert_one_line_error(rc, err, "another run", "material.G was 0.1, now 0.5")
    (out / "arguments.json").write_text(json.dumps(saved))
    rc, _, _ = run_cli(["collapse", "--resume", str(out), "--t-end", "2"], capsys)
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["t_end"] == 2 and summary["G"] == 0.1
    assert summary["record"]["material"]["G"] == 0.1


def test_api_resume_checks_the_record(tmp_path):
    ck = tmp_path / "ck.npz"
    kw = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.5, checkpoint=ck, rtol=None)
    jv.collapse(jv.OldroydB(0.1, float("inf"), 0.79), t_end=1.0, **kw)
    with pytest.raises(ValueError, match="material.eta_s was 0.79, now 0.5"):
        jv.collapse(jv.OldroydB(0.1, float("inf"), 0.5), t_end=2.0, resume=ck, **kw)
    with pytest.raises(ValueError, match="numerics.dt"):
        jv.collapse(jv.OldroydB(0.1, float("inf"), 0.79), t_end=2.0, resume=ck,
                    **{**kw, "dt": 0.25})


def test_adaptive_resume_goes_on_with_the_step_it_had(tmp_path):
    """With ``rtol`` the checkpoint keeps the controller's next step: the resumed run takes
    it (rather than restarting at ``dt``), and it ends within the error tolerance of an
    uninterrupted run (which did not clip a step to t = 3, so its steps differ; an
    interrupted run resumes exactly: tests/test_defaults.py)."""
    ck = tmp_path / "ck.npz"
    mat = jv.OldroydB(0.1, float("inf"), 0.79)
    kw = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.05, rtol=1e-4)
    first = jv.collapse(mat, t_end=3.0, checkpoint=ck, **kw)
    dt_next = float(np.load(ck)["dt_next"])
    assert dt_next > 2 * kw["dt"]  # the controller had grown the step
    more = jv.collapse(mat, t_end=6.0, resume=ck, **kw)
    full = jv.collapse(mat, t_end=6.0, **kw)
    n = len(first.history["t"])
    assert more.history["dt"][n] == pytest.approx(min(dt_next, 6.0 - 3.0), rel=1e-12)
    # local errors of rtol 1e-4 on h ~ 1, accumulated over a few tens of steps
    assert abs(more.history["h_min"][-1] - full.history["h_min"][-1]) < 1e-3
    assert more.status == full.status == "completed"


# ------------------------------------------------------------------ interrupts and kills


RUN = [*SMALL, "--rtol", "off", "--dt", "0.02", "--t-end", "4", "--checkpoint-steps", "20",
       "--checkpoint-every", "1000"]


_rows = history_rows


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "run"
    assert cli(["collapse", *RUN, "--out", str(out)]) == 0
    return np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)


def _resume(out, capsys):
    rc, _, err = run_cli(["collapse", "--resume", str(out)], capsys)
    assert rc == 0, err
    return np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)


def _same_history(resumed, full):
    """No row lost or duplicated, and the same states to the Newton tolerance: the resumed
    run refactors its Jacobian at its first step, so the iterates differ by less than the
    Newton step tolerance (rtol 1e-10)."""
    assert resumed.shape == full.shape
    np.testing.assert_array_equal(resumed[:, 0], full[:, 0])  # the same times, once each
    np.testing.assert_allclose(resumed[:, 1:11], full[:, 1:11], rtol=1e-10, atol=1e-12)


def test_sigint_saves_everything_and_resumes_exactly(tmp_path, uninterrupted, capsys):
    """A real SIGINT, sent to this process from a watcher thread once the history has 60
    rows (the CLI's handler runs in the main thread, as for a user's Ctrl-C)."""
    out = tmp_path / "run"
    with sigint_after_rows(out / "history.csv", 60):
        rc, _, err = run_cli(["collapse", *RUN, "--out", str(out)], capsys)
    assert rc == 130, err
    assert "Traceback" not in err and "--resume" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    rows = _rows(out / "history.csv")
    assert 60 <= rows < 200  # stopped mid-run, after the step in progress
    ck = _threadrun.read_checkpoint(out / "checkpoint.npz")
    assert len(ck["history_t"]) == rows  # the checkpoint holds every row written
    _same_history(_resume(out, capsys), uninterrupted)


@pytest.mark.slow
def test_kill_9_loses_no_more_than_the_last_checkpoint_interval(tmp_path, uninterrupted,
                                                                capsys):
    """``kill -9`` of a run started as a user would (a new process), then ``--resume``."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxvisco.cli", "collapse", *RUN, "--out", str(out)]
    proc = subprocess.Popen(cmd, env={**os.environ, "JAX_PLATFORMS": "cpu"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    while _rows(out / "history.csv") < 90 and proc.poll() is None:
        assert time.time() < deadline
        time.sleep(0.002)
    proc.kill()
    assert proc.wait(timeout=60) == -signal.SIGKILL
    rows = _rows(out / "history.csv")
    assert 90 <= rows < 200  # every computed row is on disk; killed mid-run
    ck = _threadrun.read_checkpoint(out / "checkpoint.npz")
    assert rows - 20 <= len(ck["history_t"]) <= rows  # a checkpoint every 20 steps
    assert (out / ".jaxvisco.lock").exists()  # left by the killed run: stale, taken over
    _same_history(_resume(out, capsys), uninterrupted)


def test_the_first_checkpoint_is_written_before_the_first_step(tmp_path):
    """A run killed while it compiles can still be resumed: the checkpoint at t = 0 is on
    disk before the first step is taken."""
    ck = tmp_path / "ck.npz"
    seen = []

    def progress(t, *_):
        if not seen:
            seen.append(float(_threadrun.read_checkpoint(ck)["t"]))

    jv.collapse(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=7, dt=0.5, t_end=1.0,
                rtol=None, checkpoint=ck, checkpoint_every=1000.0, progress=progress)
    assert seen == [0.0]


# ------------------------------------------------------------------ API validation


def test_invalid_api_options_fail_before_compiling():
    mat = jv.OldroydB(0.1, float("inf"), 0.79)
    for bad, match in (({"snapshot_every": 0}, "snapshot_every"),
                       ({"checkpoint_every": float("nan")}, "checkpoint_every"),
                       ({"max_steps": 0}, "max_steps"),
                       ({"dt": 1e-6, "t_end": 1.0, "rtol": None}, "max_steps = 100000")):
        t0 = time.perf_counter()
        with pytest.raises(ValueError, match=match):
            jv.collapse(mat, n_xi=21, n_eta=7, **{"t_end": 1.0, **bad})
        assert time.perf_counter() - t0 < 5


def test_extensibility_and_traced_parameters_are_checked():
    for build in (lambda: jv.FENEP(1.0, 1.0, -10.0), lambda: jv.FENECR(1.0, 1.0, -10.0),
                  lambda: jv.Gent(1.0, -10.0)):
        with pytest.raises(ValueError, match="L must satisfy"):
            build()
    modulus = jax.jit(lambda G: jv.OldroydB(G, 1.0, 0.1).G)
    assert float(modulus(2.0)) == 2.0
    with pytest.raises(Exception, match="G must satisfy 0 < G"):
        jax.block_until_ready(modulus(-1.0))
    slip = jax.jit(lambda a: jv.JohnsonSegalman(1.0, 1.0, a).a)
    with pytest.raises(Exception, match="a must satisfy"):
        jax.block_until_ready(slip(1.5))


# ------------------------------------------------------------------ fits


def _startup_csv(path, scale=1.0, cell=None):
    t = np.linspace(0.0, 5.0, 30)
    y = scale * (1 - np.exp(-t))
    if cell is not None:
        y[7] = cell
    np.savetxt(path, np.column_stack([t, y]), delimiter=",", header="t,sigma_xy", comments="")
    return path


FIT = ["--protocol", "startup-shear", "--rate", "1", "--model", "oldroyd-b", "--fit", "G"]


@pytest.mark.parametrize("kind,fragment", [
    ("huge-cell", "beyond 1e+100"), ("huge-all", "beyond 1e+100"),
    ("non-monotonic", "t must increase strictly"), ("duplicate", "t must increase strictly"),
    ("negative", "t must be >= 0"), ("latin-1", "not UTF-8"), ("empty", "empty"),
])
def test_fit_refuses_bad_data_files(kind, fragment, tmp_path, capsys):
    path = tmp_path / "data.csv"
    if kind == "huge-cell":
        _startup_csv(path, cell=1e308)
    elif kind == "huge-all":
        _startup_csv(path, scale=1e300)
    else:
        _startup_csv(path)
        lines = path.read_text().splitlines()
        if kind == "non-monotonic":
            lines[5], lines[6] = lines[6], lines[5]
        elif kind == "duplicate":
            lines[6] = lines[5]
        elif kind == "negative":
            lines[1] = "-1.0," + lines[1].split(",")[1]
        elif kind == "empty":
            lines = []
        text = "\n".join(lines).encode()
        path.write_bytes(text + ("# mesure à 25 °C\n".encode("latin-1")
                                 if kind == "latin-1" else b""))
    rc, _, err = run_cli(["fit", str(path), *FIT], capsys)
    assert_one_line_error(rc, err, fragment)


@pytest.mark.parametrize("flags,fragment", [
    (["--fit", "G,G"], "--fit names G twice"), (["--fit", ""], "--fit names no parameter"),
    (["--rate", "nan"], "argument --rate"), (["--rate", "0"], "--rate 0"),
    (["--strain", "nan"], "argument --strain"), (["--gamma", "nan"], "argument --gamma"),
    (["--R0", "-1"], "argument --R0"), (["--strain", "2"], "--strain does not apply"),
    (["--json", "/proc/jaxvisco-no/fit.json"], "--json"),
])
def test_fit_refuses_bad_flags_before_fitting(flags, fragment, tmp_path, capsys):
    path = _startup_csv(tmp_path / "data.csv")
    argv = ["fit", str(path), *FIT]
    for i in range(0, len(flags), 2):  # a flag given again replaces the earlier one
        argv += flags[i:i + 2]
    t0 = time.perf_counter()
    rc, _, err = run_cli(argv, capsys)
    assert_one_line_error(rc, err, fragment)
    assert time.perf_counter() - t0 < 5


def test_spreadsheet_quirks_are_read(tmp_path, capsys):
    """A UTF-8 byte-order mark and trailing commas are read as the plain file is."""
    plain = _startup_csv(tmp_path / "plain.csv")
    bom = tmp_path / "bom.csv"
    bom.write_text(plain.read_text(), encoding="utf-8-sig")
    trailing = tmp_path / "trailing.csv"
    trailing.write_text("\n".join(ln + "," for ln in plain.read_text().splitlines()))
    from jaxvisco.cli._fit import read_csv

    x0, d0 = read_csv(plain, "startup-shear")
    for p in (bom, trailing):
        x, d = read_csv(p, "startup-shear")
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(d["sigma_xy"], d0["sigma_xy"])


def test_undetermined_parameter_is_reported_never_as_zero_error(tmp_path, capsys):
    """SAOS does not depend on the Giesekus alpha (linear response): alpha is flagged as
    undetermined (JSON ``determined: false``, ``stderr: null``; exit 3), while G and lam keep
    their finite errors."""
    w = np.geomspace(0.01, 100, 20)
    path = tmp_path / "saos.csv"
    np.savetxt(path, np.column_stack([w, w**2 / (1 + w**2) * 1.1, w / (1 + w**2)]),
               delimiter=",", header="omega,g_storage,g_loss", comments="")
    out = tmp_path / "fit.json"
    rc, text, _ = run_cli(["fit", str(path), "--protocol", "saos", "--model", "giesekus",
                           "--fit", "G,lam,alpha", "--json", str(out)], capsys)
    assert rc == 3
    assert "undetermined" in text and "do not determine alpha" in text
    res = json.loads(out.read_text())
    assert res["parameters"]["alpha"] == {"value": 0.3, "stderr": None, "determined": False}
    for n in ("G", "lam"):
        assert res["parameters"][n]["determined"] and 0 < res["parameters"][n]["stderr"] < 1
    assert "NaN" not in out.read_text() and "Infinity" not in out.read_text()


def test_rms_scaling_cannot_overflow():
    """A column of values near 1e100 (the largest accepted) is scaled without overflow:
    the fit recovers G = 1e100 exactly as G = 1 at scale 1."""
    t = np.linspace(0.0, 5.0, 30)
    res = []
    for scale in (1.0, 1e100):
        exp = jv.Experiment("startup-shear", t, {"sigma_xy": scale * (1 - np.exp(-t))},
                            rate=1.0)
        r = jv.fit(jv.OldroydB(scale * 0.5, 1.0, 0.0), exp, ["G"])
        assert bool(r.converged) and all(r.determined.values())
        res.append(float(r.values["G"]) / scale)
    np.testing.assert_allclose(res, 1.0, rtol=1e-8)


# ------------------------------------------------------------------ statuses


def test_steady_needs_the_speed_to_stay_low_over_a_window():
    """A stiff thread (G = 1e3) rings: its speed dips below the threshold and rises again.
    steady is declared only after a whole window below it."""
    run = jv.collapse(jv.OldroydB(1e3, float("inf"), 0.79), eps=0.05, n_xi=21, n_eta=7,
                      dt=0.05, t_end=40.0, steady_speed=1e-6, steady_window=1.0,
                      rtol=None)
    assert run.status == "steady", run.message
    t, v = run.history["t"], run.history["max_speed"]
    # the first dip below the threshold (measured t = 1.4, speed 7e-8) rings on above it
    dip = np.flatnonzero((v < 1e-6) & (np.maximum.accumulate(v) > 1e-4))[0]
    assert np.any(v[dip:] >= 1e-6)
    last_above = np.flatnonzero(v >= 1e-6)[-1]
    assert t[-1] - t[last_above + 1] >= 1.0 - 1e-9  # measured: steady at t = 3.2


def test_failed_run_keeps_only_states_that_passed_the_energy_test():
    """Method I at Oh = 1e-3 goes unstable at the thread/drop junction near t = 12. Without
    the energy test the last rows called good already carry the blow-up (measured on
    21 x 7: kinetic energy 4.9 -> 6.2 in the last two steps while h_min rises at 0.64 per
    unit time); with it the run stops at the first step whose free energy rises faster
    than 1e-3 E(0) per unit time (measured: t = 11.8, kinetic energy 3.2), and every kept
    state has a non-increasing energy to that tolerance."""
    run = jv.collapse(jv.OldroydB(0.0119, float("inf"), 1e-3), eps=0.05, n_xi=21, n_eta=7,
                      dt=0.1, t_end=40.0, rtol=None)
    assert run.status == "failed" and "free energy rose" in run.message, run.message
    H = run.history
    E = H["kinetic"] + H["elastic"] + H["surface"]
    assert np.all(np.diff(E) <= 1e-3 * E[0] * np.diff(H["t"]))
    assert H["kinetic"][-1] < 4.0  # the collapse's own kinetic energy, no blow-up
    np.testing.assert_array_equal(run.u, run.snapshots[-1])
