"""``jaxvisco sweep`` (issue 35): the spec refused with one line naming the bad key, a sweep's
table against its runs, resume without recomputing, a worker killed mid-sweep, and the same
table through a dask.distributed cluster."""

import csv
import multiprocessing
import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from jaxvisco.cli._main import main
from jaxvisco.cli._sweep import bead_ratios, count_beads, read_sweep_spec

SPEC = """[scene]
fidelity = "1d"
nxi = 61
t-end = 30
lam = "inf"
[sweep]
G = [0.01, 0.05]
Oh = { log = [0.3, 1.0], n = 2 }
[record]
times = [10, 20, 40]
"""


def _rows(folder):
    with open(folder / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("text, match", [
    ("[scene]\nnxi = 61\n[sweeps]\nG = [1]\n", "unknown table [sweeps]"),
    ("[scene]\nnxy = 61\n[sweep]\nG = [0.1]\n", "[scene] nxy: not an option"),
    ("[scene]\nout = 'x'\n[sweep]\nG = [0.1]\n", "that a sweep takes"),
    ("[sweep]\nG = 0.1\n", "[sweep] G: expected a list or a table"),
    ("[sweep]\nG = { log = [0.0, 1.0], n = 3 }\n", "log needs positive ends"),
    ("[sweep]\nG = { range = [0.1, 1.0] }\n", "needs one of range, log, lhs and n"),
    ("[sweep]\nG = { lhs = [0.1, 1.0], n = 4 }\nOh = { lhs = [0.1, 1.0], n = 5 }\n",
     "need the same n"),
    ("[scene]\nG = 0.1\n[sweep]\nG = [0.1]\n", "G is both in [scene] and [sweep]"),
    ("[sweep]\nG = [0.1]\n[record]\ntimes = 3\n", "times must be a list"),
    ("[sweep]\nG = [0.1]\n[record]\nsteps = [3]\n", "[record] steps: unknown"),
    ("[sweep]\nG = [-0.1]\n", "not a valid collapse call"),
    ("[sweep]\nG = [0.1]\n[engine]\nbatch = 4\n", "batch applies to a slender-jet scene"),
    ("[scene]\nfidelity = '1d'\nrtol = 'off'\n[sweep]\nG = [0.1]\n[engine]\nbatch = 0\n",
     "batch must be a positive integer"),
    ("[sweep]\nG = [0.1]\n[engine]\nworkers = 4\n", "[engine] workers: unknown"),
])
def test_a_bad_spec_is_refused_with_one_line(tmp_path, capsys, text, match):
    (tmp_path / "s.toml").write_text(text)
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert match in err[-1], err
    assert not (tmp_path / "o" / "results.csv").exists()  # nothing run


def test_the_points_of_a_spec():
    """Lists and log ranges multiply; a Latin hypercube puts one point in each of n equal
    strata of every lhs option."""
    spec = read_sweep_spec_text(SPEC)
    assert [(p["G"], p["Oh"]) for p in spec["points"]] == [
        (0.01, 0.3), (0.01, 1.0), (0.05, 0.3), (0.05, 1.0)]
    assert spec["log"] == ["Oh"] and spec["times"] == [10.0, 20.0, 40.0]
    lhs = read_sweep_spec_text("[sweep]\nG = { lhs = [0.0, 1.0], n = 8 }\n"
                               "Oh = { lhs = [1.0, 3.0], n = 8 }\neps = [0.05, 0.1]\n")
    assert len(lhs["points"]) == 16
    for name, (a, b) in (("G", (0.0, 1.0)), ("Oh", (1.0, 3.0))):
        v = np.array([p[name] for p in lhs["points"][:8]])
        assert sorted(np.floor((v - a) / (b - a) * 8).astype(int)) == list(range(8))


def test_beads_of_analytic_profiles():
    """On z in [0, 2 pi] (mirror planes at both ends, the main drop at 2 pi): a thread of
    radius 0.1, stepping up to 0.15 at z = 1.6, holding a satellite of radius 0.4 at the
    neck's plane and a bead of 0.36 at z = 2: the satellite's ratio is 0.4 / 0.1 = 4, the
    bead's 0.36 / 0.15 = 2.4 (its col is the higher of its two, the thread on the drop's
    side). A thread with 2% ripples has none at or above 1.05, one with an odd-even ripple
    of +-50% (ratio 3, but each col one point away) none resolved; the cosine bridge of the
    scene has no maximum but the main drop."""
    z = np.linspace(0, 2 * np.pi, 401)
    drop = 1.5 * np.exp(-((z - 2 * np.pi) / 0.8) ** 2)
    thread = 0.1 + 0.05 * (1 + np.tanh((z - 1.6) / 0.02)) / 2 + drop
    h = np.maximum.reduce([thread, 0.4 * np.exp(-(z / 0.3) ** 2),
                           0.36 * np.exp(-((z - z[128]) / 0.1) ** 2)])  # z[128] ~ 2.01
    np.testing.assert_allclose(sorted(bead_ratios(h)), [2.4, 4.0], rtol=1e-3)
    assert count_beads(h) == 2 and count_beads(h, ratio=3.0) == 1
    rippled = thread * (1 + 0.02 * np.sin(40 * z))
    assert len(bead_ratios(rippled)) > 5 and np.all(bead_ratios(rippled) < 1.05)
    assert count_beads(rippled) == 0
    odd_even = thread * (1 + 0.5 * (-1.0) ** np.arange(z.size))
    assert len(bead_ratios(odd_even, min_points=1)) > 100 and count_beads(odd_even) == 0
    assert len(bead_ratios(1 - 0.05 * np.cos(z / 2))) == 0


BATCHED = """[scene]
fidelity = "1d"
model = "oldroyd-b"
G = 0.0395
nxi = 101
rtol = "off"
dt = 0.25
t-end = 30
[sweep]
lam = [3.0, 30.0]
Oh = [0.2, 0.79]
[record]
times = [10, 20]
[engine]
batch = 4
"""


def test_a_batched_slender_sweep_finds_the_satellite_bead(tmp_path, capsys):
    """Four elasto-capillary threads (Oldroyd-B, G = 0.0395) as one vmapped batch at the
    slender-jet level in fixed steps: every row has its profiles and beads. At De = 3 a
    satellite bead (at least twice its thread's radius, over two stored profiles) forms at
    Oh = 0.2 and none at Oh = 0.79, where the profile has no maximum but the main drop: a
    satellite bead needs inertia (Bhat et al. 2010, Nature Phys. 6, 625). The De = 3,
    Oh = 0.2 thread then outruns the fixed mesh: its row is failed, held at its last good
    state, with the others complete."""
    (tmp_path / "s.toml").write_text(BATCHED)
    out = tmp_path / "o"
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "1"]) == 0
    assert "in batches of 4" in capsys.readouterr().out
    rows = {(float(r["lam"]), float(r["Oh"])): r for r in _rows(out)}
    assert len(rows) == 4
    for r in rows.values():
        P = np.load(os.path.join(r["folder"], "profiles.npz"))
        assert P["t"][-1] == pytest.approx(float(r["t_final"]), rel=1e-15)
        assert float(r["h_min_final"]) == pytest.approx(P["h"][-1].min(), rel=1e-15)
        assert int(r["beads_max"]) == max(min(count_beads(a), count_beads(b))
                                          for a, b in zip(P["h"][1:], P["h"][:-1]))
    bead, none = rows[(3.0, 0.2)], rows[(3.0, 0.79)]
    assert int(bead["beads_max"]) >= 1 and float(bead["bead_ratio_max"]) >= 2.0
    assert int(none["beads_max"]) == 0 and float(none["bead_ratio_max"]) == 1.0
    assert bead["status"] == "failed" and "fixed mesh" in bead["reason"]
    assert float(bead["t_final"]) < 30
    assert all(rows[k]["status"] == "completed" for k in ((3.0, 0.79), (30.0, 0.2), (30.0, 0.79)))
    assert (out / "bead_map.png").stat().st_size > 5000


def test_the_example_specs_load():
    """examples/sweep.toml (3 x 3 adaptive 1D points) and examples/beads.toml (16 x 16 1D
    points in fixed steps, batched, log-spaced over the Deborah and Ohnesorge numbers)."""
    root = Path(__file__).resolve().parents[2] / "examples"
    small = read_sweep_spec(root / "sweep.toml")
    assert len(small["points"]) == 9 and small["batch"] is None
    beads = read_sweep_spec(root / "beads.toml")
    assert len(beads["points"]) == 256 and beads["batch"] == 1
    assert beads["log"] == ["lam", "Oh"] and beads["points"][-1] == {"lam": 100.0, "Oh": 3.0}
    # fixed steps batch on a moving mesh too (the default batch on a CPU: 1); adaptive do not
    moving = '[scene]\nfidelity = "1d"\nrtol = "off"\nmesh = "thinning"\n[sweep]\nG = [0.1]\n'
    assert read_sweep_spec_text(moving)["batch"] == 1
    assert read_sweep_spec_text(moving.replace('rtol = "off"\n', ""))["batch"] is None


def read_sweep_spec_text(text):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.toml"
        p.write_text(text)
        return read_sweep_spec(p)


def test_a_sweep_tables_its_runs_and_resumes(tmp_path, capsys):
    """Four 1D points on two workers: each row is its run's summary (status, final h_min) and
    its history at the recorded times (empty beyond t_end); the run again computes nothing;
    a row removed from the table is the only point computed again."""
    (tmp_path / "s.toml").write_text(SPEC)
    out = tmp_path / "o"
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "2"]) == 0
    rows = _rows(out)
    assert sorted(int(r["point"]) for r in rows) == [0, 1, 2, 3]
    for r in rows:
        H = np.genfromtxt(os.path.join(r["folder"], "history.csv"), delimiter=",", names=True)
        assert r["status"] == "completed" and float(r["t_final"]) == 30.0
        assert float(r["h_min_final"]) == pytest.approx(H["h_min"][-1], rel=1e-15)
        assert float(r["h_min_at_10"]) == pytest.approx(np.interp(10, H["t"], H["h_min"]),
                                                        rel=1e-15)
        assert r["h_min_at_40"] == ""
    # a stiffer, more viscous bridge collapses less by t = 30
    by = {(float(r["G"]), float(r["Oh"])): float(r["h_min_final"]) for r in rows}
    assert by[(0.05, 1.0)] > by[(0.01, 1.0)] and by[(0.05, 1.0)] > by[(0.05, 0.3)]
    assert (out / "regime_map.png").stat().st_size > 5000
    capsys.readouterr()
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out)]) == 0
    assert "4 already in" in capsys.readouterr().out and len(_rows(out)) == 4
    lines = (out / "results.csv").read_text().splitlines()
    (out / "results.csv").write_text("\n".join(lines[:-1]) + "\n")
    gone = lines[-1].split(",")[0]
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out)]) == 0
    assert f"point {gone} " in capsys.readouterr().out
    assert sorted(int(r["point"]) for r in _rows(out)) == [0, 1, 2, 3]


@pytest.mark.slow
def test_a_killed_worker_loses_no_point(tmp_path, capsys):
    """SIGKILL to a worker while the first points run: the pool starts again, every point is
    in the table once, and each completed."""
    (tmp_path / "s.toml").write_text(SPEC)
    out = tmp_path / "o"
    killed = []

    def kill_one():
        deadline = time.time() + 120
        while time.time() < deadline and not (out / "runs" / "0000" / "log.txt").exists():
            time.sleep(0.05)
        children = multiprocessing.active_children()
        if children:
            os.kill(children[0].pid, signal.SIGKILL)
            killed.append(children[0].pid)

    t = threading.Thread(target=kill_one)
    t.start()
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "2"])
    t.join()
    assert killed, "no worker to kill"
    assert code == 0
    assert "a worker died" in capsys.readouterr().out
    rows = _rows(out)
    assert sorted(int(r["point"]) for r in rows) == [0, 1, 2, 3]
    assert all(r["status"] == "completed" for r in rows)


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_table(tmp_path):
    """The same four points through a dask.distributed LocalCluster (the sweep extra): the
    same statuses and final radii as the local pool, to round-off."""
    distributed = pytest.importorskip("dask.distributed", reason="pip install -e '.[sweep]'")
    (tmp_path / "s.toml").write_text(SPEC)
    assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "local"),
                 "--workers", "2"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "dask"),
                     "--scheduler", cluster.scheduler_address]) == 0
    a = {r["point"]: r for r in _rows(tmp_path / "local")}
    b = {r["point"]: r for r in _rows(tmp_path / "dask")}
    assert set(a) == set(b) == {"0", "1", "2", "3"}
    for k in a:
        assert a[k]["status"] == b[k]["status"]
        assert float(a[k]["h_min_final"]) == pytest.approx(float(b[k]["h_min_final"]),
                                                           rel=1e-12)
