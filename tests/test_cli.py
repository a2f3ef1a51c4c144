"""The command line: `jaxvisco fit` on CSV files, and the `jaxvisco rheometry` tour."""

import json

import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco import rheometry as rh
from jaxvisco._cli import main


def _write_csv(path, header, rows):
    lines = [",".join(header)] + [",".join(f"{v:.17g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_fit_startup_shear_csv(tmp_path, capsys):
    truth = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
    ts = np.linspace(0.1, 8.0, 40)
    r = rh.startup_shear(truth, 1.0, ts)
    rng = np.random.default_rng(1)
    sx = np.asarray(r.sigma_xy) * (1 + 0.01 * rng.standard_normal(ts.size))
    n1 = np.asarray(r.n1) * (1 + 0.01 * rng.standard_normal(ts.size))
    data = tmp_path / "startup.csv"
    _write_csv(data, ["t", "sigma_xy", "n1"], np.column_stack([ts, sx, n1]))
    out = tmp_path / "fit.json"
    code = main(["fit", str(data), "--protocol", "startup-shear", "--rate", "1.0",
                 "--model", "giesekus", "--fit", "G,lam,alpha", "--fixed", "eta_s=0.1",
                 "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "alpha" in printed and "(fixed)" in printed
    summary = json.loads(out.read_text())
    assert summary["converged"] and summary["fixed"] == {"eta_s": 0.1}
    for name, truth_value in dict(G=2.0, lam=1.5, alpha=0.3).items():
        p = summary["parameters"][name]
        assert abs(p["value"] - truth_value) < 3 * p["stderr"]
    assert (tmp_path / "fit.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "content, args, match",
    [
        ("rate,sigma_xy\n1,2\n2,3\n", ["--protocol", "startup-shear", "--rate", "1"],
         "first column must be 't'"),
        ("t,stress\n1,2\n2,3\n", ["--protocol", "startup-shear", "--rate", "1"], "'stress'"),
        ("t,sigma_xy\n1,2\n2,x\n", ["--protocol", "startup-shear", "--rate", "1"], "line 3"),
        ("t,sigma_xy\n1,2\n2\n", ["--protocol", "startup-shear", "--rate", "1"], "line 3"),
        ("t,sigma_xy\n1,2\n2,3\n", ["--protocol", "startup-shear"], "--rate"),
        ("omega,g_loss\n1,2\n2,3\n", ["--protocol", "saos", "--fit", "G,beta"], "beta"),
    ],
)
def test_fit_bad_input_is_reported(tmp_path, capsys, content, args, match):
    data = tmp_path / "bad.csv"
    data.write_text(content)
    argv = ["fit", str(data), "--model", "oldroyd-b", "--fit", "G"] + args
    code = main(argv)
    assert code == 2
    assert match in capsys.readouterr().err


@pytest.mark.slow
def test_rheometry_tour(tmp_path, capsys):
    """The README's first command: the tour prints its table and writes figure and JSON."""
    assert main(["rheometry", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "Oldroyd-B" in printed and "no steady" in printed
    summary = json.loads((tmp_path / "rheometry.json").read_text())
    ob = summary["models"]["Oldroyd-B"]
    assert ob["eta_0"] == pytest.approx(1.1, rel=1e-8)  # eta_s + G lam
    assert ob["caber_rate_times_3lam"] == pytest.approx(1.0, rel=1e-2)
    assert (tmp_path / "rheometry.png").stat().st_size > 10_000
