"""The example data of examples/ (issue 37): every file reads as the protocol it is for, the
spec file loads, and (slow) the generator reproduces the committed files from the parameters
it states."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from jaxvisco.cli._fit import read_csv, read_spec

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
FILES = {"startup_rate0.3.csv": "startup-shear", "startup_rate1.csv": "startup-shear",
         "startup_rate3.csv": "startup-shear", "saos.csv": "saos",
         "rheometer_export.txt": "saos", "flow.csv": "steady-shear",
         "saos_spectrum.csv": "saos", "creep.csv": "creep", "laos.csv": "laos",
         "thinning.csv": "thinning"}


def test_every_example_file_reads_as_its_protocol():
    assert {p.name for p in EXAMPLES.iterdir() if p.suffix in (".csv", ".txt")} == set(FILES)
    for name, protocol in FILES.items():
        x, data = read_csv(EXAMPLES / name, protocol)
        assert x.size >= 20 and data and all(np.all(np.isfinite(v)) for v in data.values())


def test_the_rheometer_export_is_the_saos_file_in_other_units():
    """Tabs, a units row in kPa and decimal commas: after conversion to SI the same numbers
    as saos.csv, to the 10 digits both files hold."""
    x0, d0 = read_csv(EXAMPLES / "saos.csv", "saos")
    x1, d1 = read_csv(EXAMPLES / "rheometer_export.txt", "saos")
    np.testing.assert_allclose(x1, x0, rtol=1e-9)
    for k in d0:
        np.testing.assert_allclose(d1[k], d0[k], rtol=1e-9)


def test_the_spec_file_loads():
    spec = read_spec(EXAMPLES / "fit.toml")
    assert spec["model"] == "giesekus" and len(spec["data"]) == 4


@pytest.mark.slow
def test_the_generator_reproduces_the_files(tmp_path):
    """examples/make_data.py from its stated parameters and seed writes the committed files
    again (to the rheometry solves' rtol 1e-9, far below the 1% noise)."""
    spec = importlib.util.spec_from_file_location("make_data", EXAMPLES / "make_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.make(tmp_path)
    for name, protocol in FILES.items():
        x0, d0 = read_csv(EXAMPLES / name, protocol)
        x1, d1 = read_csv(tmp_path / name, protocol)
        np.testing.assert_allclose(x1, x0, rtol=1e-9)
        for k in d0:
            np.testing.assert_allclose(d1[k], d0[k], rtol=1e-7, atol=1e-12)
