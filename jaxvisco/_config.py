"""Float64 policy.

jaxvisco computes in float64 only. Importing the package turns on ``jax_enable_x64``
(this is announced in the package docstring and README). Every public entry point calls
:func:`ensure_x64`, which raises a clear error if a user switched x64 off again after the
import, so that nothing ever runs silently in float32.
"""

import jax

jax.config.update("jax_enable_x64", True)


def ensure_x64() -> None:
    """Raise ``RuntimeError`` unless JAX is running with 64-bit floats."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "jaxvisco needs float64: jax_enable_x64 was switched off after jaxvisco was "
            "imported. Re-enable it with jax.config.update('jax_enable_x64', True)."
        )
