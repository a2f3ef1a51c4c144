"""A newcomer's first hour (issue 37): one set of defaults for Python and the command line,
and every public entry callable as its docstring documents it."""

import inspect

import pytest

import jaxvisco as jv
from jaxvisco.cli import _main
from jaxvisco.thread import _defaults, _equilibrium, _eulerian, _mixed


class _Called(Exception):
    pass


def _cli_call(monkeypatch, tmp_path, module, name, argv):
    """The keywords with which ``jaxvisco ARGV`` calls ``module.name``: the call is caught
    before anything compiles."""
    seen = {}

    def fake(*args, **kw):
        seen.update(kw)
        raise _Called

    monkeypatch.setattr(module, name, fake)
    with pytest.raises(_Called):
        _main.main([*argv, "--out", str(tmp_path / "out")])
    return seen


def _defaults_of(fn):
    return {k: p.default for k, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


@pytest.mark.parametrize("method, module, fn, table", [
    ("eulerian", _eulerian, "collapse", _defaults.EULERIAN),
    ("mixed", _mixed, "collapse_mixed", _defaults.MIXED)])
def test_the_command_line_runs_the_python_defaults(monkeypatch, tmp_path, method, module, fn,
                                                   table):
    """``jaxvisco collapse`` with nothing given passes the very values that a Python call with
    nothing given uses (before: 9 x 201, adaptive, t_end 1000, steady 1e-5 on the command line
    against 11 x 301, fixed steps, t_end 200, steady 1e-6 in Python; method II's dt 0.1
    against 0.01)."""
    python = _defaults_of(getattr(module, fn))
    kw = _cli_call(monkeypatch, tmp_path, module, fn, ["collapse", "--method", method])
    shared = [k for k in kw if k in python and k not in ("checkpoint", "resume", "progress")]
    assert {"eps", "n_xi", "n_eta", "dt", "t_end", "rtol", "steady_speed", "h_break",
            "checkpoint_every"} <= set(shared)
    for k in shared:
        assert kw[k] == python[k], (k, kw[k], python[k])
    for k, v in table.items():  # the table is what both read
        if k in python:
            assert python[k] == v, k
    for k in ("steady_window", "energy_rtol", "max_steps"):  # run options, through drive
        assert kw[k] == _defaults.DRIVE[k] == inspect.signature(
            jv.thread._threadrun.drive).parameters[k].default


def test_the_equilibrium_command_runs_the_python_defaults(monkeypatch, tmp_path):
    python = _defaults_of(_equilibrium.elastic_equilibrium)
    kw = _cli_call(monkeypatch, tmp_path, _equilibrium, "elastic_equilibrium",
                   ["equilibrium"])
    for k in ("eps", "n_xi", "n_eta", "G_start"):
        assert kw[k] == python[k] == _defaults.EQUILIBRIUM[k], k


def test_the_cli_material_is_the_fig3_scene():
    args = _main.build_parser().parse_args(["collapse"])
    assert (args.G, args.Oh, args.lam) == (0.0119, 0.79, "inf")  # the paper's Fig. 3
    assert dict(_defaults.MATERIAL) == {"G": args.G, "Oh": args.Oh, "lam": args.lam}
