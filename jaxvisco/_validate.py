"""Parameter checks that run at construction, eagerly, before any compilation."""

import contextlib
import math
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import ensure_x64


def as_param(value, name: str) -> jax.Array:
    """Convert a parameter to a float64 JAX array (tracers pass through untouched)."""
    ensure_x64()
    if isinstance(value, jax.core.Tracer):
        return value
    arr = jnp.asarray(value, dtype=jnp.float64)
    if arr.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    return arr


def _concrete(value):
    if isinstance(value, jax.core.Tracer):
        return None
    return float(np.asarray(value))


_trust = threading.local()


@contextlib.contextmanager
def trusted():
    """Build objects from values that were checked already (a material's energy and
    relaxation laws, rebuilt from its fields inside traced code) without checking again: no
    ``error_if`` in the hot residual."""
    before = getattr(_trust, "on", False)
    _trust.on = True
    try:
        yield
    finally:
        _trust.on = before


def check(name: str, value, *, lower=None, upper=None, lower_open=False, upper_open=False,
          allow_inf=False, hint: str = ""):
    """Check ``lower (<|<=) value (<|<=) upper`` and return ``value``.

    A concrete value is checked now (``ValueError``). A traced value (a parameter under
    ``jit``/``vmap``/``grad``) is returned wrapped in ``equinox.error_if``, so the same
    condition raises when the compiled code runs; use the returned value."""
    if getattr(_trust, "on", False):
        return value
    lo = "" if lower is None else f"{lower:g} {'<' if lower_open else '<='} "
    hi = "" if upper is None else f" {'<' if upper_open else '<='} {upper:g}"
    v = _concrete(value)
    if v is None:
        x = jnp.asarray(value)
        bad = jnp.isnan(x) if allow_inf else ~jnp.isfinite(x)
        if lower is not None:
            bad = bad | ((x <= lower) if lower_open else (x < lower))
        if upper is not None:
            bad = bad | ((x >= upper) if upper_open else (x > upper))
        return eqx.error_if(value, bad, f"{name} must satisfy {lo}{name}{hi}{hint} "
                                        f"(checked inside jit)")
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {v}{hint}")
    bad = False
    if lower is not None:
        bad |= v <= lower if lower_open else v < lower
    if upper is not None:
        bad |= v >= upper if upper_open else v > upper
    if bad:
        raise ValueError(f"{name} must satisfy {lo}{name}{hi}, got {v}{hint}")
    return value
