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
