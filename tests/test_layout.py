"""The package layout (issue 30): the public API of before, the fitting half loaded on first
use, and imports that run one way between the subpackages."""

import ast
import subprocess
import sys
from pathlib import Path

import jaxvisco as jv

PACKAGE = Path(jv.__file__).parent

# every name ``import jaxvisco as jv`` offered before the subpackages (71, listed at 3d21697)
PUBLIC = """AbstractEnergy AbstractFlowCurve AbstractMaterial AbstractRelaxation Bingham
CarreauYasuda Collapse Continuation Cross EquilibriumState Experiment FENECR FENECRRelaxation
FENEP FENEPRelaxation FitResult FlowSolution FunctionEnergy Gent Giesekus GiesekusRelaxation
HerschelBulkley InvariantRelaxation JohnsonSegalman LCM LinearRelaxation Material MixedScene
MixedState MooneyRivlin MultiMode NeoHookean NewtonResult Newtonian OldroydA OldroydB PTT
PTTRelaxation PowerLaw RoliePoly RoliePolyRelaxation RunStatus Scene SecondInvariant
SpectrumFit Thread ThreadState UCM collapse collapse_fixed collapse_mixed collapse_mixed_fixed
conformation_rate elastic_equilibrium extension_gradient finger_tensor fit fit_loss
fit_spectrum invariants lower_convected maxwell_modes parameter_names predict rheometry
shear_gradient shear_modulus slip_convected slip_velocity_gradient solve_flow
upper_convected""".split()

# what each part may import: the command line over both halves; fitting over rheometry and
# the thread (a thinning experiment runs the thread scene); the thread over the solver core and
# the materials; the base modules under all
BASE = {"_config", "_validate", "_status", "_compile_cache"}
ALLOWED = {
    "base": set(),
    "materials": {"base"},
    "rheometry": {"base", "materials"},
    "fitting": {"base", "materials", "rheometry", "solver", "thread"},
    "solver": {"base"},
    "thread": {"base", "materials", "solver"},
    "cli": {"base", "materials", "rheometry", "fitting", "solver", "thread", "top"},
}


def test_public_names_are_those_of_before():
    assert len(PUBLIC) == 71
    missing = [n for n in PUBLIC if not hasattr(jv, n)]
    assert not missing, missing


def test_fitting_loads_on_first_use():
    """``import jaxvisco`` (the CLI's main job) does not import diffrax, optimistix or optax;
    the first ``jv.fit`` does."""
    code = ("import sys, jaxvisco as jv; "
            "assert not [m for m in ('diffrax', 'optimistix', 'optax') if m in sys.modules]; "
            "jv.fit; assert 'optax' in sys.modules and 'jaxvisco.fitting._fit' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def _part(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    if len(rel) == 1:
        return "top" if rel[0] == "__init__.py" else "base"
    return rel[0]


def _imported_parts(path: Path):
    """The parts (subpackages, "base" or "top") that a module imports, from its relative
    and absolute imports."""
    tree = ast.parse(path.read_text())
    here = path.relative_to(PACKAGE).parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(here[:len(here) - node.level + 1])
                mod = base + (node.module.split(".") if node.module else [])
                if not mod:  # ``from .. import x``: x names a module of the top package
                    mod = [node.names[0].name]
            elif node.module and node.module.split(".")[0] == "jaxvisco":
                mod = node.module.split(".")[1:] or ["__init__"]
            else:
                continue
            head = mod[0]
            yield node.lineno, ("base" if head in BASE else "top" if head in ("__init__",
                                "__version__") else head)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "jaxvisco":
                    yield node.lineno, "top"


def test_imports_run_one_way():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        part = _part(path)
        if part == "top":
            continue
        for line, other in _imported_parts(path):
            if other != part and other not in ALLOWED[part]:
                # the run record names the package version (a constant of the top package)
                if (part, other) == ("thread", "top") and path.name == "_threadrun.py":
                    continue
                bad.append(f"{path.relative_to(PACKAGE)}:{line} ({part}) imports {other}")
    assert not bad, "\n".join(bad)


def test_every_subpackage_is_a_folder_of_private_modules():
    for sub in ("materials", "rheometry", "fitting", "solver", "thread", "cli"):
        mods = [p.name for p in (PACKAGE / sub).glob("*.py")]
        assert "__init__.py" in mods
        assert all(m.startswith("_") for m in mods), (sub, mods)


def test_the_export_key_reads_every_subpackage(tmp_path):
    """The command line's stored traced programs are keyed by a digest of the package's
    source: a change in any subpackage's module must change it (before the subpackages,
    the digest read the top folder alone)."""
    import shutil

    from jaxvisco import _compile_cache

    copy = tmp_path / "jaxvisco"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    digest = _compile_cache._source_digest.__wrapped__  # not the per-process cache
    before = digest(copy)
    target = copy / "fitting" / "_fit.py"
    target.write_text(target.read_text() + "\n# changed\n")
    assert digest(copy) != before
