"""The command line: `jaxvisco fit` on CSV files, and the `jaxvisco rheometry` tour."""

import json

import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco import rheometry as rh
from jaxvisco.cli._main import main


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


def _saos_csv(path, model, omegas, rel_noise=0.0, seed=0, errors=False):
    r = rh.saos(model, omegas)
    rng = np.random.default_rng(seed)
    gp, gpp = np.asarray(r.g_storage), np.asarray(r.g_loss)
    cols, header = [omegas, gp * (1 + rel_noise * rng.standard_normal(omegas.size))], \
        ["omega", "g_storage"]
    if errors:
        cols.append(np.maximum(rel_noise, 1e-3) * gp)
        header.append("g_storage_err")
    cols.append(gpp * (1 + rel_noise * rng.standard_normal(omegas.size)))
    header.append("g_loss")
    _write_csv(path, header, np.column_stack(cols))
    return path


def test_joint_fit_of_several_files_reports_statistics(tmp_path, capsys):
    """Two SAOS files (two frequency windows, one with a g_storage_err column) fitted
    jointly: the JSON lists both experiments, the per-experiment residuals, a symmetric
    correlation matrix with unit diagonal, and chi2_red, AIC, BIC consistent with the
    residuals (n ln(RSS/n) + 2p and + p ln n)."""
    truth = jv.OldroydB(2.0, 0.5, eta_s=0.0)
    a = _saos_csv(tmp_path / "low.csv", truth, np.geomspace(0.01, 1.0, 12), 0.01, 1)
    b = _saos_csv(tmp_path / "high.csv", truth, np.geomspace(1.0, 100.0, 12), 0.01, 2,
                  errors=True)
    out = tmp_path / "fit.json"
    code = main(["fit", "--data", f"{a}:saos", "--data", f"{b}:saos", "--model", "ucm",
                 "--fit", "G,lam", "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "chi2_red" in printed and "correlation: G-lam" in printed
    s = json.loads(out.read_text())
    assert [e["file"] for e in s["experiments"]] == [str(a), str(b)]
    assert [e["errors_given"] for e in s["experiments"]] == [False, True]
    assert s["n_data"] == 48
    C = np.array(s["correlation"]["matrix"])
    np.testing.assert_allclose(C, C.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(C), 1.0, atol=1e-12)
    r = np.concatenate([np.concatenate([v for v in e["residuals"].values()])
                        for e in s["residuals"]])
    n, p, rss = r.size, 2, float(np.sum(r**2))
    assert n == 48
    np.testing.assert_allclose(s["chi2_red"], rss / (n - p), rtol=1e-10)
    np.testing.assert_allclose(s["aic"], n * np.log(rss / n) + 2 * p, rtol=1e-10)
    np.testing.assert_allclose(s["bic"], n * np.log(rss / n) + p * np.log(n), rtol=1e-10)
    for name, value in (("G", 2.0), ("lam", 0.5)):
        prm = s["parameters"][name]
        assert prm["determined"] and abs(prm["value"] - value) < 4 * prm["stderr"]
    assert (tmp_path / "fit.png").stat().st_size > 1000


@pytest.mark.parametrize("argv, match", [
    (["--data", "{f}"], "expected PATH:PROTOCOL"),
    (["--data", "{f}:nope"], "unknown protocol 'nope'"),
    (["--data", "{f}:saos:rate=1"], "rate does not apply to protocol saos"),
    (["--data", "{f}:startup-shear"], "needs rate"),
    (["--data", "{f}:startup-shear:rate=0"], "rate = 0"),
    (["--data", "{f}:saos:rate"], "expected NAME=VALUE"),
    (["{f}", "--data", "{f}:saos"], "not both"),
    (["--data", "{f}:saos", "--protocol", "saos"], "--protocol belongs to the single-file"),
    ([], "no data"),
    (["{f}"], "needs --protocol"),
])
def test_data_specs_are_checked_before_fitting(tmp_path, capsys, argv, match):
    f = _saos_csv(tmp_path / "saos.csv", jv.OldroydB(1.0, 1.0), np.geomspace(0.1, 10, 5))
    code = main(["fit", *[a.format(f=f) for a in argv], "--model", "ucm", "--fit", "G"])
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1, err


def test_error_column_needs_its_observable(tmp_path, capsys):
    f = tmp_path / "bad.csv"
    _write_csv(f, ["omega", "g_loss", "g_storage_err"], [[1.0, 2.0, 0.1], [2.0, 3.0, 0.1]])
    assert main(["fit", str(f), "--protocol", "saos", "--model", "ucm", "--fit", "G"]) == 2
    assert "no column 'g_storage'" in capsys.readouterr().err


@pytest.mark.slow
def test_joint_cli_fit_recovers_the_generating_parameters(tmp_path, capsys):
    """Start-up shear at rates 0.3, 1 and 3 (sigma_xy and N1 with 1% errors given per point)
    plus SAOS over four decades, generated from Giesekus G = 2, lam = 1.5, alpha = 0.3,
    eta_s = 0.1, fitted jointly from the CLI: every parameter within 2 standard errors
    (measured 1.7, 1.7, 1.8 and 0.6 of them)."""
    truth = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
    rng = np.random.default_rng(3)
    ts = np.linspace(0.1, 8, 30)
    argv = ["fit"]
    for rate in (0.3, 1.0, 3.0):
        r = rh.startup_shear(truth, rate, ts)
        sx, n1 = np.asarray(r.sigma_xy), np.asarray(r.n1)
        e1, e2 = 0.01 * np.abs(sx) + 1e-4, 0.01 * np.abs(n1) + 1e-4
        path = tmp_path / f"startup{rate}.csv"
        _write_csv(path, ["t", "sigma_xy", "sigma_xy_err", "n1", "n1_err"],
                   np.column_stack([ts, sx + e1 * rng.standard_normal(ts.size), e1,
                                    n1 + e2 * rng.standard_normal(ts.size), e2]))
        argv += ["--data", f"{path}:startup-shear:rate={rate}"]
    w = np.geomspace(1e-2, 1e2, 25)
    s = rh.saos(truth, w)
    gp, gpp = np.asarray(s.g_storage), np.asarray(s.g_loss)
    path = tmp_path / "saos.csv"
    _write_csv(path, ["omega", "g_storage", "g_storage_err", "g_loss", "g_loss_err"],
               np.column_stack([w, gp * (1 + 0.01 * rng.standard_normal(w.size)), 0.01 * gp,
                                gpp * (1 + 0.01 * rng.standard_normal(w.size)), 0.01 * gpp]))
    out = tmp_path / "joint.json"
    code = main(argv + ["--data", f"{path}:saos", "--model", "giesekus",
                        "--fit", "G,lam,alpha,eta_s", "--json", str(out)])
    assert code == 0, capsys.readouterr().out
    res = json.loads(out.read_text())
    assert abs(res["chi2_red"] - 1) < 0.3  # the given errors are the noise's
    for name, value in dict(G=2.0, lam=1.5, alpha=0.3, eta_s=0.1).items():
        prm = res["parameters"][name]
        assert abs(prm["value"] - value) < 2 * prm["stderr"], (name, prm)


def test_rheometer_exports_are_read_in_si(tmp_path):
    """The same SAOS data as a plain CSV, as a tab-separated export with a units row (Hz,
    kPa), decimal commas and trailing tabs, and as a semicolon file with bracketed units:
    equal after conversion to SI (omega = 2 pi f, 1 kPa = 1000 Pa), to the 12 digits
    written."""
    from jaxvisco.cli._fit import read_csv

    f = np.array([0.1, 1.0, 10.0])
    gp, gpp = np.array([12.5, 480.0, 1900.0]), np.array([150.0, 520.0, 700.0])
    plain = tmp_path / "plain.csv"
    _write_csv(plain, ["omega", "g_storage", "g_loss"],
               np.column_stack([2 * np.pi * f, gp, gpp]))
    export = tmp_path / "export.txt"
    rows = ["omega\tg_storage\tg_loss\t", "Hz\tkPa\tkPa\t"] + [
        "\t".join(f"{v:.12g}".replace(".", ",") for v in row) + "\t"
        for row in np.column_stack([f, gp / 1e3, gpp / 1e3])]
    export.write_text("\n".join(rows) + "\n")
    semi = tmp_path / "semi.csv"
    semi.write_text("omega;g_storage;g_loss\n[rad/s];[Pa];[Pa]\n" + "\n".join(
        ";".join(f"{v:.12g}".replace(".", ",") for v in row)
        for row in np.column_stack([2 * np.pi * f, gp, gpp])) + "\n")
    x0, d0 = read_csv(plain, "saos")
    for path in (export, semi):
        x, d = read_csv(path, "saos")
        np.testing.assert_allclose(x, x0, rtol=1e-11)
        for k in d0:
            np.testing.assert_allclose(d[k], d0[k], rtol=1e-11)


def test_unknown_unit_is_named(tmp_path, capsys):
    path = tmp_path / "u.csv"
    path.write_text("t,sigma_xy\ns,psi\n0,1\n1,2\n")
    assert main(["fit", str(path), "--protocol", "startup-shear", "--rate", "1",
                 "--model", "ucm", "--fit", "G"]) == 2
    err = capsys.readouterr().err
    assert "unknown unit 'psi' of column 'sigma_xy'" in err and len(err.splitlines()) == 1


def test_json_to_stdout_and_absolute_sigma(tmp_path, capsys, monkeypatch):
    """``--json -`` prints the JSON alone on stdout (the report goes to stderr) and writes no
    file named ``-``; ``--absolute-sigma`` takes the NAME_err columns as the errors: the
    standard errors then differ from the rescaled ones by sqrt(chi2_red) exactly."""
    truth = jv.OldroydB(2.0, 0.5, eta_s=0.0)
    path = _saos_csv(tmp_path / "s.csv", truth, np.geomspace(0.01, 100.0, 20), 0.01, 4,
                     errors=True)
    lines = path.read_text().splitlines()  # g_loss needs errors too for --absolute-sigma
    path.write_text("\n".join([lines[0] + ",g_loss_err"] + [
        ln + f",{0.01 * float(ln.split(',')[-1]):.17g}" for ln in lines[1:]]) + "\n")
    base = ["fit", "--data", f"{path}:saos", "--model", "ucm", "--fit", "G,lam", "--json", "-"]
    monkeypatch.chdir(tmp_path)
    results = []
    for extra in ([], ["--absolute-sigma"]):
        assert main(base + extra) == 0
        out, err = capsys.readouterr()
        results.append(json.loads(out))
        assert "chi2_red" in err
    assert not (tmp_path / "-").exists() and not (tmp_path / "-.png").exists()
    rel, ab = results
    assert ab["absolute_sigma"] and not rel["absolute_sigma"]
    for n in ("G", "lam"):
        ratio = rel["parameters"][n]["stderr"] / ab["parameters"][n]["stderr"]
        np.testing.assert_allclose(ratio, np.sqrt(rel["chi2_red"]), rtol=1e-6)
    f2 = _saos_csv(tmp_path / "plain.csv", truth, np.geomspace(0.1, 10.0, 5))
    assert main(["fit", "--data", f"{f2}:saos", "--model", "ucm", "--fit", "G",
                 "--absolute-sigma"]) == 2
    assert "needs a NAME_err column" in capsys.readouterr().err


# --------------------------------------------------------------------------- issue 15


def test_modes_fit_names_the_spectrum_by_relaxation_time(tmp_path, capsys):
    """``--model maxwell --modes 2`` on SAOS of a two-mode spectrum: the JSON has G_1, G_2,
    lam_1 < lam_2 (ordered by lam) within 3 standard errors, and the mode count."""
    truth = jv.maxwell_modes([1e3, 1e2], [0.01, 0.3])
    f = _saos_csv(tmp_path / "saos.csv", truth, np.geomspace(0.3, 3e3, 25), 0.01, 7)
    out = tmp_path / "modes.json"
    assert main(["fit", "--data", f"{f}:saos", "--model", "maxwell", "--modes", "2",
                 "--json", str(out), "--plot", str(tmp_path / "m.png")]) == 0, \
        capsys.readouterr().out
    s = json.loads(out.read_text())
    assert s["modes"] == 2 and s["weighting"] == "relative"
    p = s["parameters"]
    assert set(p) == {"G_1", "G_2", "lam_1", "lam_2"} and p["lam_1"]["value"] < p["lam_2"]["value"]
    for name, value in dict(G_1=1e3, lam_1=0.01, G_2=1e2, lam_2=0.3).items():
        assert abs(p[name]["value"] - value) < 3 * p[name]["stderr"], (name, p[name])
    assert s["correlation"]["names"] == ["G_1", "lam_1", "G_2", "lam_2"]


def _fit_json(tmp_path, argv, name, capsys):
    out = tmp_path / name
    code = main(argv + ["--json", str(out), "--plot", str(tmp_path / (name + ".png"))])
    assert code == 0, capsys.readouterr()
    return json.loads(out.read_text())


def test_spec_file_with_vendor_columns_equals_data_options(tmp_path, capsys):
    """A TOML spec carrying the model, the fit and two [[data]] tables, one of them a vendor
    export with its own column names and units in the header ("Angular frequency
    [rad/s]", "Storage modulus (kPa)") renamed by the built-in aliases and a ``columns``
    table: the same fit as the repeated --data form, to the optimiser's tolerance."""
    truth = jv.OldroydB(2.0, 0.5)
    a = _saos_csv(tmp_path / "a.csv", truth, np.geomspace(0.01, 1.0, 8), 0.01, 1)
    b = _saos_csv(tmp_path / "b.csv", truth, np.geomspace(1.0, 100.0, 8), 0.01, 2)
    x = np.loadtxt(b, delimiter=",", skiprows=1)
    vendor = tmp_path / "vendor.txt"
    vendor.write_text("Angular frequency [rad/s]\tStorage modulus (kPa)\tLoss mod. (kPa)\n"
                      + "\n".join(f"{w:.17g}\t{g / 1e3:.17g}\t{h / 1e3:.17g}" for w, g, h in x)
                      + "\n")
    spec = tmp_path / "fit.toml"
    spec.write_text('model = "ucm"\nfit = ["G", "lam"]\n\n[[data]]\nfile = "a.csv"\n'
                    'protocol = "saos"\n\n[[data]]\nfile = "vendor.txt"\nprotocol = "saos"\n'
                    'temperature = 25\ncolumns = { "Loss mod." = "g_loss" }\n')
    by_spec = _fit_json(tmp_path, ["fit", "--spec", str(spec)], "spec.json", capsys)
    by_flags = _fit_json(tmp_path, ["fit", "--data", f"{a}:saos", "--data", f"{b}:saos",
                                    "--model", "ucm", "--fit", "G,lam"], "flags.json", capsys)
    for n in ("G", "lam"):
        np.testing.assert_allclose(by_spec["parameters"][n]["value"],
                                   by_flags["parameters"][n]["value"], rtol=1e-8)
    assert by_spec["experiments"][1]["options"] == {"temperature": 25.0}


@pytest.mark.parametrize("text, match", [
    ('model = "ucm"\nfit = "G"\n', "fit has the wrong type"),
    ('modle = "ucm"\n', "unknown key 'modle'"),
    ('model = "ucm"\nfit = ["G"]\n[[data]]\nprotocol = "saos"\n', 'needs file'),
    ('model = "ucm"\nfit = ["G"]\n[[data]]\nfile = "a.csv"\nprotocol = "saos"\nrate = "x"\n',
     "rate must be a number"),
    ('model = "ucm"\nfit = ["G"]\n', "no [[data]] tables"),
    ('model = "ucm"\nweighting = "log"\n', "weighting must be one of"),
    ("model = \n", "not valid TOML"),
])
def test_bad_spec_is_one_line(tmp_path, capsys, text, match):
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    assert main(["fit", "--spec", str(spec)]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1, err


def test_data_from_standard_input(tmp_path, capsys, monkeypatch):
    import io

    truth = jv.OldroydB(2.0, 0.5)
    f = _saos_csv(tmp_path / "s.csv", truth, np.geomspace(0.1, 10.0, 8))
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(f.read_bytes())))
    s = _fit_json(tmp_path, ["fit", "-", "--protocol", "saos", "--model", "ucm",
                             "--fit", "G,lam"], "stdin.json", capsys)
    assert s["parameters"]["G"]["value"] == pytest.approx(2.0, rel=1e-8)


@pytest.mark.slow
def test_creep_and_laos_data_sets_fit_oldroyd_b(tmp_path, capsys):
    """A creep compliance and a LAOS stress waveform, generated from Oldroyd-B, fitted
    jointly through --data specs with their conditions: the generating G, lam."""
    truth = jv.OldroydB(2.0, 1.5, eta_s=0.1)
    ts = np.linspace(0.0, 6.0, 25)
    c = rh.creep(truth, 0.7, ts)
    _write_csv(tmp_path / "creep.csv", ["t", "compliance"],
               np.column_stack([ts, np.asarray(c.compliance)]))
    lt = np.linspace(0.05, 6.0, 40)
    la = rh.laos(truth, 2.0, 3.0, lt)
    _write_csv(tmp_path / "laos.csv", ["t", "sigma_xy", "n1"],
               np.column_stack([lt, np.asarray(la.sigma_xy), np.asarray(la.n1)]))
    s = _fit_json(tmp_path, ["fit", "--data", f"{tmp_path / 'creep.csv'}:creep:stress=0.7",
                             "--data", f"{tmp_path / 'laos.csv'}:laos:strain=2,omega=3",
                             "--model", "oldroyd-b", "--fit", "G,lam", "--fixed", "eta_s=0.1"],
                  "cl.json", capsys)
    # noise-free data: the optimum is the truth to the solves' ~1e-8
    assert s["parameters"]["G"]["value"] == pytest.approx(2.0, rel=1e-6)
    assert s["parameters"]["lam"]["value"] == pytest.approx(1.5, rel=1e-6)


def test_flow_curve_models_from_the_cli(tmp_path, capsys):
    """Herschel-Bulkley from a flow curve with 2% noise, started from the values the CLI reads
    off the data: within 3 standard errors; a flow curve refuses non-steady data."""
    truth = jv.HerschelBulkley(3.0, 1.2, 0.6)
    rates = np.geomspace(1e-3, 1e2, 30)
    y = np.asarray(rh.steady_shear(truth, rates).sigma_xy)
    y = y * (1 + 0.02 * np.random.default_rng(2).standard_normal(y.size))
    f = tmp_path / "fc.csv"
    _write_csv(f, ["rate", "sigma_xy", "sigma_xy_err"], np.column_stack([rates, y, 0.02 * y]))
    s = _fit_json(tmp_path, ["fit", "--data", f"{f}:steady-shear", "--model",
                             "herschel-bulkley", "--fit", "tau_y,K,n", "--absolute-sigma"],
                  "hb.json", capsys)
    for n, v in dict(tau_y=3.0, K=1.2, n=0.6).items():
        assert abs(s["parameters"][n]["value"] - v) < 3 * s["parameters"][n]["stderr"]
    g = _saos_csv(tmp_path / "s.csv", jv.OldroydB(1.0, 1.0), np.geomspace(0.1, 10, 5))
    assert main(["fit", "--data", f"{g}:saos", "--model", "power-law", "--fit", "K,n"]) == 2
    assert "steady-shear data only" in capsys.readouterr().err


@pytest.mark.slow
def test_second_cli_fit_in_a_new_process_reuses_the_cache(tmp_path):
    """The same fit twice, each in a new process, with one --cache-dir: the second finds
    the traced programs and the compiled code, and its fit phase (wall_time_s: tracing,
    compiling and solving) is at least 5x faster. Results equal to the last digit."""
    import subprocess
    import sys

    truth = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
    ts = np.linspace(0.1, 8, 30)
    r = rh.startup_shear(truth, 1.0, ts)
    _write_csv(tmp_path / "s.csv", ["t", "sigma_xy", "n1"],
               np.column_stack([ts, np.asarray(r.sigma_xy), np.asarray(r.n1)]))
    w = _saos_csv(tmp_path / "w.csv", truth, np.geomspace(0.1, 100, 12))
    runs = []
    for k in range(2):
        out = tmp_path / f"o{k}.json"
        subprocess.run([sys.executable, "-m", "jaxvisco.cli", "fit", "--data",
                        f"{tmp_path / 's.csv'}:startup-shear:rate=1", "--data", f"{w}:saos",
                        "--model", "giesekus", "--fit", "G,lam,alpha", "--fixed", "eta_s=0.1",
                        "--cache-dir", str(tmp_path / "cache"), "--json", str(out)],
                       check=True, capture_output=True, timeout=600)
        runs.append(json.loads(out.read_text()))
    assert runs[0]["parameters"] == runs[1]["parameters"]
    assert runs[1]["wall_time_s"] * 5 < runs[0]["wall_time_s"], [r["wall_time_s"] for r in runs]
    assert list((tmp_path / "cache" / "exports").glob("*.jaxexport"))


def test_per_experiment_parameters(tmp_path, capsys):
    """A 'temperature series': two SAOS sweeps of one modulus and two relaxation times.
    --per-experiment lam fits G shared and lam@1, lam@2, each within 3 standard errors; the
    same through lam@k names in --fit."""
    files = []
    for k, lam in enumerate((0.5, 2.0), 1):
        files.append(_saos_csv(tmp_path / f"T{k}.csv", jv.OldroydB(3.0, lam),
                               np.geomspace(0.01, 100.0, 12), 0.01, k))
    data = [a for k, f in enumerate(files, 1) for a in ("--data", f"{f}:saos:temperature={k}")]
    s = _fit_json(tmp_path, ["fit", *data, "--model", "ucm", "--fit", "G,lam",
                             "--per-experiment", "lam"], "per.json", capsys)
    p = s["parameters"]
    assert set(p) == {"G", "lam@1", "lam@2"}
    for name, value in dict(G=3.0, **{"lam@1": 0.5, "lam@2": 2.0}).items():
        assert abs(p[name]["value"] - value) < 3 * p[name]["stderr"], (name, p[name])
    t = _fit_json(tmp_path, ["fit", *data, "--model", "ucm", "--fit", "G,lam@1,lam@2"],
                  "at.json", capsys)
    assert t["parameters"] == p
    assert main(["fit", *data, "--model", "ucm", "--fit", "G,lam@3"]) == 2
    assert "there are 2 data sets" in capsys.readouterr().err
    assert main(["fit", *data, "--model", "ucm", "--fit", "lam,lam@1"]) == 2
    assert "either shared" in capsys.readouterr().err


# ----------------------------------------------------------------- help texts (issue 37)


def _help(argv, capsys):
    assert main([*argv, "--help"]) == 0
    return capsys.readouterr().out


def test_help_texts_show_defaults_and_no_markup(capsys):
    """Every command's --help: no reStructuredText backticks, each option with a default
    shows it, and the options a newcomer asks about have a description."""
    from jaxvisco.cli._main import build_parser

    parser = build_parser()
    top = _help([], capsys)
    assert "``" not in top and "COMMAND --help" in top
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        text = _help([name], capsys)
        assert "``" not in text, name
        assert p.description, name
        for a in p._actions:
            if a.help and a.default not in (None, False) and a.dest != "help":
                flag = a.option_strings[-1] if a.option_strings else a.dest
                assert f"(default: {a.default})" in " ".join(text.split()), (name, flag)
    fit = " ".join(_help(["fit"], capsys).split())
    assert "the optimiser" in fit and "most optimiser steps" in fit


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"jaxvisco {jv.__version__}"


def test_equilibrium_takes_the_rate_type_names_of_its_elastic_limits():
    """The README's Python example uses jv.UCM(1, inf): --model ucm (or oldroyd-b) is the
    neo-Hookean solid, lcm (oldroyd-a) the lower-convected one."""
    from jaxvisco.cli._main import ENERGY_ALIASES, _elastic_material, build_parser

    for alias, name in ENERGY_ALIASES.items():
        args = build_parser().parse_args(["equilibrium", "--model", alias])
        args.model = ENERGY_ALIASES[args.model]
        ref = build_parser().parse_args(["equilibrium", "--model", name])
        a, b = _elastic_material(args), _elastic_material(ref)
        A = np.diag([2.0, 0.7, 1 / 1.4])
        np.testing.assert_allclose(np.asarray(a.stress(A)), np.asarray(b.stress(A)),
                                   rtol=1e-14)


def test_flow_curve_over_decades_is_fitted_by_relative_errors(tmp_path, capsys):
    """Carreau-Yasuda(10, 0.1, 1, 2, 0.5), 1% noise on the stress over rates 1e-2..1e3 (the
    stress spans 0.1 to 400): the default weighting (auto: relative, the data span more than
    a decade) recovers the five parameters within 3 standard errors (measured: within 1.1).
    The RMS weighting fits the large stresses only: there ``a`` came out 3.2 +- 4.9, and the
    report flags it (error above the value) instead of calling it determined."""
    truth = jv.CarreauYasuda(10.0, 0.1, 1.0, 2.0, 0.5)
    rates = np.geomspace(1e-2, 1e3, 30)
    rng = np.random.default_rng(4)
    sigma = np.asarray(rh.steady_shear(truth, rates).sigma_xy)
    sigma = sigma * (1 + 0.01 * rng.standard_normal(rates.size))
    data = tmp_path / "flow.csv"
    _write_csv(data, ["rate", "sigma_xy"], np.column_stack([rates, sigma]))
    argv = ["fit", "--data", f"{data}:steady-shear", "--model", "carreau-yasuda", "--fit",
            "eta0,eta_inf,lam,a,n"]
    s = _fit_json(tmp_path, argv, "auto.json", capsys)
    assert s["weighting"] == "auto"
    for name, value in dict(eta0=10.0, eta_inf=0.1, lam=1.0, a=2.0, n=0.5).items():
        p = s["parameters"][name]
        assert abs(p["value"] - value) < 3 * p["stderr"], (name, p)
        assert not p["error_exceeds_value"]
    rms = _fit_json(tmp_path, argv + ["--weighting", "rms"], "rms.json", capsys)
    flagged = [n for n, p in rms["parameters"].items() if p["error_exceeds_value"]]
    assert flagged == ["a"]


def _thinning_csv(path, *, si=None):
    """h_min(t) of the De = 60 thread at the 0D level with 1% noise, in the scene's units or
    (``si = (rho, gamma, R0)``) in s and mm."""
    t = np.linspace(1.0, 200.0, 40)
    exp = jv.Experiment("thinning", t, np.ones_like(t), fidelity="0d")
    h = np.array(jv.predict(jv.OldroydB(G=0.0395, lam=60.0, eta_s=0.79), exp)["h_min"])
    h *= 1 + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    if si is None:
        _write_csv(path, ["t", "h_min"], np.column_stack([t, h]))
    else:
        rho, gamma, R0 = si
        T = (rho * R0**3 / gamma) ** 0.5
        _write_csv(path, ["t [s]", "h_min [mm]"], np.column_stack([t * T, h * R0 * 1e3]))


@pytest.mark.slow
def test_fit_thinning_csv(tmp_path, capsys):
    """``jaxvisco fit --data FILE:thinning:...`` (issue 34): the same fit from data in the
    scene's units and from data in SI (rho = 1000 kg/m^3, gamma = 0.06 N/m, R0 = 1 mm), the
    window line fit beside it in the JSON, and the figure."""
    _thinning_csv(tmp_path / "thin.csv")
    _thinning_csv(tmp_path / "si.csv", si=(1000.0, 0.06, 1e-3))
    out = {}
    for name, cond in (("thin", "fidelity=0d"), ("si", "fidelity=0d,rho=1000,gamma=0.06,"
                                                       "R0=0.001")):
        code = main(["fit", "--data", f"{tmp_path / name}.csv:thinning:{cond}", "--model",
                     "oldroyd-b", "--fit", "G,lam,eta_s", "--init", "G=0.03,lam=50,eta_s=0.6",
                     "--json", str(tmp_path / f"{name}.json")])
        printed = capsys.readouterr().out
        assert code == 0, printed
        out[name] = json.loads((tmp_path / f"{name}.json").read_text())
    a, b = out["thin"], out["si"]
    for n, truth in dict(G=0.0395, lam=60.0, eta_s=0.79).items():
        p = a["parameters"][n]
        assert abs(p["value"] - truth) < 3 * p["stderr"], (n, p)
        # the units' round trip costs round-off only (the optimiser's tolerance 1e-10)
        assert b["parameters"][n]["value"] == pytest.approx(p["value"], rel=1e-7)
    w = a["window_fits"]["1"]
    assert w["window"][1] == 200.0 and abs(w["lambda_E"] / 60.0 - 1) < 0.05
    assert b["scene_units"]["time_s"] == pytest.approx((1000 * 1e-9 / 0.06) ** 0.5)
    assert (tmp_path / "thin.png").stat().st_size > 10_000


@pytest.mark.parametrize("cond, args, match", [
    ("fidelity=0d,rho=1000", [], "need all of rho, gamma and R0"),
    ("fidelity=4d", [], "fidelity must be one of"),
    ("fidelity=0d,rate=1", [], "rate does not apply to protocol thinning"),
    ("fidelity=0d", ["--init", "t0=1"], "t0 is a condition of a thinning data set"),
    ("fidelity=0d", ["--modes", "2"], "thread levels of a thinning data set"),
    ("fidelity=1d,mesh=curved", [], "mesh must be one of fixed, moving, thinning"),
    ("fidelity=0d,mesh=moving", [], "mesh does not apply to fidelity 0d"),
])
def test_fit_thinning_bad_input_is_reported(tmp_path, capsys, cond, args, match):
    _write_csv(tmp_path / "thin.csv", ["t", "h_min"],
               np.column_stack([np.arange(1.0, 6.0), np.linspace(0.9, 0.5, 5)]))
    code = main(["fit", "--data", f"{tmp_path / 'thin.csv'}:thinning:{cond}", "--model",
                 "oldroyd-b", "--fit", "G", *args])
    assert code == 2
    assert match in capsys.readouterr().err


def test_a_thinning_data_set_takes_the_mesh_as_a_word(tmp_path):
    """``mesh=moving`` on the command line and ``mesh = "moving"`` in a spec reach the
    experiment (nothing runs)."""
    from jaxvisco.cli._fit import _data_spec, _experiment, read_spec

    csv = tmp_path / "thin.csv"
    _write_csv(csv, ["t", "h_min"], np.column_stack([np.arange(1.0, 6.0),
                                                      np.linspace(0.9, 0.5, 5)]))
    path, protocol, options = _data_spec(f"{csv}:thinning:fidelity=1d,mesh=moving,nxi=101")
    exp = _experiment(path, protocol, options, "--data")
    assert exp.options["mesh"] == "moving" and exp.options["n_xi"] == 101
    spec = tmp_path / "fit.toml"
    spec.write_text('model = "oldroyd-b"\nfit = ["G"]\n[[data]]\nfile = "thin.csv"\n'
                    'protocol = "thinning"\nfidelity = "2d"\nmesh = "thinning"\n')
    (file, protocol, options, columns), = read_spec(spec)["data"]
    exp = _experiment(file, protocol, options, "--spec", columns)
    assert exp.options["fidelity"] == "2d" and exp.options["mesh"] == "thinning"
