"""Parameter checks that run at construction, eagerly, before any compilation."""

import math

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


def check(name: str, value, *, lower=None, upper=None, lower_open=False, upper_open=False,
          allow_inf=False, hint: str = "") -> None:
    """Check ``lower (<|<=) value (<|<=) upper`` for a concrete value; skip tracers."""
    v = _concrete(value)
    if v is None:
        return
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {v}{hint}")
    bad = False
    if lower is not None:
        bad |= v <= lower if lower_open else v < lower
    if upper is not None:
        bad |= v >= upper if upper_open else v > upper
    if bad:
        lo = "" if lower is None else f"{lower} {'<' if lower_open else '<='} "
        hi = "" if upper is None else f" {'<' if upper_open else '<='} {upper}"
        raise ValueError(f"{name} must satisfy {lo}{name}{hi}, got {v}{hint}")
