import atexit
import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

import jaxvisco  # noqa: F401  (enables x64)

jax.config.update("jax_enable_x64", True)
# the CLI's persistent cache stays out of the user's home folder: tests that measure it pass
# --cache-dir (subprocesses inherit this)
os.environ.setdefault("JAXVISCO_COMPILE_CACHE", "0")

# Most of the suite's time is XLA compiling (about 2/3, measured). The two xdist workers
# share one persistent cache for this session, so a program that both compile (the same
# small thread scene in several CLI tests, say) is compiled once. The folder is made by the
# first process (the controller) and handed to the workers through the environment.
if "JAXVISCO_TEST_CACHE" not in os.environ:
    os.environ["JAXVISCO_TEST_CACHE"] = tempfile.mkdtemp(prefix="jaxvisco-test-cache-")
    # removed by the process that made it, when the session ends
    atexit.register(shutil.rmtree, os.environ["JAXVISCO_TEST_CACHE"], ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAXVISCO_TEST_CACHE"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def random_spd(rng, n, *, unimodular=True, scale=1.0):
    """n random SPD 3x3 tensors, det = 1 when unimodular (the paper's det A = 1)."""
    M = rng.standard_normal((n, 3, 3)) * scale
    A = np.eye(3) + 0.5 * (M @ np.swapaxes(M, -1, -2))
    if unimodular:
        A = A / np.linalg.det(A)[:, None, None] ** (1 / 3)
    return A


def random_traceless(rng, n=None, scale=1.0):
    shape = (3, 3) if n is None else (n, 3, 3)
    L = rng.standard_normal(shape) * scale
    return L - np.trace(L, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3
