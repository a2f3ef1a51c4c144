"""Float64 policy.

jaxvisco computes in float64 only. Importing the package turns on ``jax_enable_x64``
(this is announced in the package docstring and README). Every public entry point calls
:func:`ensure_x64`, which raises a clear error if a user switched x64 off again after the
import, so that nothing ever runs silently in float32.
"""

import functools

import equinox as eqx
import jax

jax.config.update("jax_enable_x64", True)


def ensure_x64() -> None:
    """Raise ``RuntimeError`` unless JAX is running with 64-bit floats."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "jaxvisco needs float64: jax_enable_x64 was switched off after jaxvisco was "
            "imported. Re-enable it with jax.config.update('jax_enable_x64', True)."
        )


@functools.cache
def solver_compile_options() -> dict:
    """XLA options for the thread's time step (:mod:`jaxvisco.solver._bdf`).

    On the CPU: XLA's LLVM-IR fusion emitters instead of its newer MLIR ones
    (``xla_cpu_use_fusion_emitters=False``). The main job's step then compiles in 8-10 s
    instead of 12-13 s, with half the launch's peak memory, and steps as fast (measured on
    this project's 2-core machine: README). The equilibrium's solve compiles slower with them
    (12.8 s against 10.3 s on 11 x 301), so it does not use them. The result is empty where
    the backend is not the CPU, or where this jaxlib does not know the option (probed once,
    on a trivial program)."""
    if jax.default_backend() != "cpu":
        return {}
    return _if_known({"xla_cpu_use_fusion_emitters": False})


def _if_known(options: dict) -> dict:
    """``options`` if XLA compiles a trivial program with them, else ``{}``."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=options).lower(1.0).compile()
    except Exception:  # noqa: BLE001  (an option this jaxlib does not have)
        return {}
    return options


def solver_jit(fun, **jitkwargs):
    """``eqx.filter_jit(fun, **jitkwargs)`` with :func:`solver_compile_options`, built at the
    first call (the backend is known then, not at import); ``.lower(*args)`` as for the
    jitted function."""

    @functools.cache
    def compiled():
        return eqx.filter_jit(fun, **jitkwargs, compiler_options=solver_compile_options())

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return compiled()(*args, **kwargs)

    call.lower = lambda *args, **kwargs: compiled().lower(*args, **kwargs)
    return call
