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
from jaxvisco.cli._sweep import read_sweep_spec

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
