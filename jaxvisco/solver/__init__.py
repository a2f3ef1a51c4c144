"""The solver core the thread methods share, as pure functions: grids and their
finite-difference and Chebyshev operators (``_grid``), residuals in local form and their
Jacobians by the chain rule (``_local``), block-banded assembly and LU (``_banded``),
Newton (``_newton``) and variable-step BDF2 with checkpoints and events (``_bdf``). Private
building blocks: the public names live on :mod:`jaxvisco`."""
