import contextlib
import os
import signal
import threading
import time

import jax
import numpy as np


class _Compiles(list):
    def __init__(self):
        super().__init__()
        self.names = []


@contextlib.contextmanager
def compilations():
    """A list that collects the duration of every XLA compilation inside the block (a
    ``jax.monitoring`` listener, removed on exit); its ``names`` the compiled functions'."""
    seen = _Compiles()

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            seen.append(duration)
            seen.names.append(kwargs.get("fun_name", ""))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def central_difference(f, x, h):
    """(f(x + h) - f(x - h)) / (2h); truncation error O(h^2 f''')."""
    return (f(x + h) - f(x - h)) / (2 * h)


def deviatoric(S):
    S = np.asarray(S)
    return S - np.trace(S, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3


def linear_growth_rate(k: float, Oh: float, G: float = 0.0) -> float:
    """Growth rate omega of a mode exp(omega t + i k z) of a viscous cylinder in vacuum
    (Rayleigh, Chandrasekhar; design brief, section 3): the positive real root of det M = 0,
    bracketed by 0 and the inviscid rate.

    With a modulus ``G`` (an elastic solid, lam = inf, undeformed at t = 0) the linearised
    stress is ``Oh (grad v + grad v^T) + G (grad u + grad u^T)`` with ``v = omega u`` for the
    mode: the same problem with the viscosity ``Oh + G / omega`` (the Kelvin-Voigt
    correspondence), so the same determinant with that viscosity; ``Oh = 0`` is the
    inviscid elastic solid, ``l^2 = k^2 + omega^2 / G``."""
    import math

    from scipy.optimize import brentq
    from scipy.special import iv, ivp

    x = k

    def det(w):
        nu = Oh + G / w
        l = math.sqrt(x**2 + w / nu)
        M = np.array([[x * iv(1, x), iv(1, l), -w],
                      [2 * x**2 * iv(1, x), (x**2 + l**2) / x * iv(1, l), 0.0],
                      [w * iv(0, x) + 2 * nu * x**2 * ivp(1, x), 2 * nu * l * ivp(1, l),
                       -(1 - x**2)]])
        return np.linalg.det(M)

    w_inv = math.sqrt(x * iv(1, x) * (1 - x**2) / iv(0, x))
    # G > 0: det -> sign of the static (w -> 0) limit; scan for the first sign change
    ws = np.linspace(1e-6, w_inv, 2001)
    d = np.array([det(w) for w in ws])
    i = int(np.flatnonzero(np.diff(np.sign(d)))[0])
    return brentq(det, ws[i], ws[i + 1])


def history_rows(path) -> int:
    """Data rows of a history.csv written so far (0 before it exists)."""
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


@contextlib.contextmanager
def sigint_after_rows(path, rows: int):
    """A real SIGINT to this process, from a watcher thread, once ``path`` (a history.csv)
    holds ``rows`` rows: the CLI's handler runs in the main thread, as for a user's
    Ctrl-C."""

    def watch():
        while history_rows(path) < rows:
            time.sleep(0.002)
        os.kill(os.getpid(), signal.SIGINT)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    yield
    watcher.join(timeout=60)


def code_blocks(path):
    """The fenced code blocks of a Markdown file: ``(language, first line number, text)``."""
    from pathlib import Path

    blocks, lang, start, lines = [], None, 0, []
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.startswith("```"):
            if lang is None:
                lang, start, lines = line[3:].strip() or "text", i + 1, []
            else:
                blocks.append((lang, start, "\n".join(lines) + "\n"))
                lang = None
        elif lang is not None:
            lines.append(line)
    return blocks


def shell_commands(text):
    """The commands of a ``bash`` block, one per line, without comments (``# ...``); the
    installing ``pip install ... &&`` in front of a command is left out (the environment
    that runs them is installed), and so is the test command itself."""
    out = []
    for line in text.splitlines():
        line = line.split("  #")[0].strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("pip install"):
            line = line.partition("&&")[2].strip()
        if line and not line.startswith("python -m pytest"):
            out.append(line)
    return out


def documented_files(root):
    """The Markdown files whose code blocks a user runs: the README, the examples' README and
    the documentation pages."""
    from pathlib import Path

    root = Path(root)
    return [root / "README.md", root / "examples" / "README.md",
            *sorted((root / "docs").glob("*.md"))]


def documented_blocks(root):
    """Every ``python`` and ``bash`` block of :func:`documented_files`: ``(file relative to
    root, line, language, text)``."""
    from pathlib import Path

    out = []
    for path in documented_files(root):
        for lang, line, text in code_blocks(path):
            if lang in ("python", "bash"):
                out.append((str(path.relative_to(Path(root))), line, lang, text))
    return out


def run_block(lang, text, cwd, *, timeout=3600):
    """Run one documented block in ``cwd`` as a user would (a ``python`` block as a script,
    a ``bash`` block command by command, with this interpreter's ``bin`` on the path and the
    compilation cache off): ``[{"command", "returncode", "wall_s", "output"}]``, stopping at
    the first command that fails."""
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ, MPLBACKEND="Agg", JAXVISCO_COMPILE_CACHE="0",
               PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    env.pop("JAXVISCO_TEST_CACHE", None)
    if lang == "python":
        (Path(cwd) / "block.py").write_text(text)
        commands = [("python block.py", [sys.executable, "block.py"])]
    else:
        commands = [(c, ["bash", "-c", c]) for c in shell_commands(text)]
    results = []
    for shown, argv in commands:
        t0 = time.perf_counter()
        r = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                           timeout=timeout)
        results.append({"command": shown, "returncode": r.returncode,
                         "wall_s": time.perf_counter() - t0,
                         "output": (r.stdout + r.stderr)[-4000:]})
        if r.returncode != 0:
            break
    return results


def fresh_folder(tmp, root):
    """A folder that looks like the repository's root to the documented commands: the
    example data (linked), nothing else."""
    from pathlib import Path

    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "examples").symlink_to(Path(root) / "examples")
    return tmp
