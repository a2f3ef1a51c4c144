"""The README and the documentation pages say what the code does (issues 36 and 37): every
command and Python block in them runs as written from the repository root, the performance
page is the benchmarks' JSON, and the site builds without warnings."""

import importlib.util
import shlex
import sys
from pathlib import Path

import pytest
from helpers import documented_blocks, documented_files, fresh_folder, run_block, shell_commands

from jaxvisco.cli._main import build_parser

ROOT = Path(__file__).resolve().parent.parent
BLOCKS = documented_blocks(ROOT)
IDS = [f"{f}:{line}" for f, line, _, _ in BLOCKS]


def _page_module():
    spec = importlib.util.spec_from_file_location("make_performance",
                                                  ROOT / "docs" / "make_performance.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_performance_page_is_what_the_json_gives():
    """docs/performance.md is generated from benchmarks/results/*.json; a re-run benchmark
    without a regenerated page (or a hand edit of the page) fails here."""
    page = (ROOT / "docs" / "performance.md").read_text()
    assert page == _page_module().render(), "run: python docs/make_performance.py"


def test_the_readme_is_short_and_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 110  # the JAX libraries' pattern (issue 36)
    first = next(b for b in BLOCKS if b[0] == "README.md")
    assert first[2] == "bash" and "jaxvisco collapse" in first[3]
    assert "python -m pytest -n 2" in first[3]
    for word in ("commit", "in a slower hour"):  # measurements live in the generated page
        assert word not in text.lower()


def test_documented_links_and_images_exist():
    import re

    for path in documented_files(ROOT):
        for target in re.findall(r"\]\(([^)#\s]+)\)", path.read_text()):
            if "://" in target:
                continue
            assert (path.parent / target).exists(), f"{path.name}: {target}"


@pytest.mark.parametrize("where, line, lang, text", BLOCKS, ids=IDS)
def test_documented_block_is_valid_as_written(where, line, lang, text):
    """Cheap, in the default run: every Python block compiles, every ``jaxvisco`` command
    parses with the command line's own parser, and every file it names exists."""
    if lang == "python":
        compile(text, f"{where}:{line}", "exec")
        return
    parser = build_parser()
    for command in shell_commands(text):
        words = shlex.split(command.split("<")[0])
        for w in words:
            if w.startswith("examples/"):
                assert (ROOT / w.split(":")[0]).exists(), (where, line, w)
        if words[0] == "jaxvisco":
            try:
                parser.parse_args(words[1:])
            except SystemExit:
                pytest.fail(f"{where}:{line}: {command!r} does not parse")
        elif words[0] == "python":
            assert (ROOT / words[1]).exists(), (where, line, command)
        else:
            pytest.fail(f"{where}:{line}: a command the test does not know: {command!r}")


@pytest.mark.slow
@pytest.mark.parametrize("where, line, lang, text", BLOCKS, ids=IDS)
def test_documented_block_runs_as_written(where, line, lang, text, tmp_path):
    """Each block, run from a fresh folder that holds the example data (as the repository's
    root does), exits 0 (`python benchmarks/readme.py` times them for the docs)."""
    cwd = fresh_folder(tmp_path / "repo", ROOT)
    for r in run_block(lang, text, cwd):
        assert r["returncode"] == 0, f"{where}:{line}: {r['command']}\n{r['output']}"


@pytest.mark.slow
def test_the_site_builds_without_warnings(tmp_path):
    """``mkdocs build --strict`` (the ``docs`` extra): every page, link, API reference and
    notebook renders, and a warning fails the build."""
    pytest.importorskip("mkdocs", reason="pip install -e '.[docs]'")
    import subprocess

    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                        str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
