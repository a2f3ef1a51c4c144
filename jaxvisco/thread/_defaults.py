"""The default thread scene and its numerics, in one place.

:func:`jaxvisco.collapse`, :func:`jaxvisco.collapse_mixed`, :func:`jaxvisco.elastic_equilibrium`
and the ``jaxvisco collapse`` / ``jaxvisco equilibrium`` commands take their defaults from these
tables, so a Python call and the command line with nothing given run the same scene the same way
(``tests/cli/test_defaults.py`` compares the signatures and the parser with them).

Method I (``EULERIAN``): the paper's Fig. 3 scene on 9 x 201 with adaptive steps, ``rtol`` 1e-4
on the deviation from the initial state, until the largest speed stays below 1e-5 (the plateau);
``benchmarks/eulerian.py`` part ``adaptive`` measures what the grid and the tolerance buy.
Method II (``MIXED``): the same scene with fixed steps of 0.1 to t = 60 (its adaptive steps,
which estimate the error on positions only, are measured on the Fig. 3 scene alone: opt in with
``rtol``); the paper's Fig. 8 used dt = 0.01. The equilibrium (``EQUILIBRIUM``): 11 x 301,
continued from G = 100 (``benchmarks/equilibrium.py``).

Only what a command line has and a Python call has not differs: the command writes its files
(checkpoint, history) into ``--out`` and names the material by flags (``--G 0.0119 --Oh 0.79
--lam inf``, the Fig. 3 material, is its default; a Python call is given a material).
"""

from types import MappingProxyType

_RUN = {"eps": 0.05, "n_xi": 201, "n_eta": 9, "dt": 0.05, "t_end": 1000.0, "rtol": 1e-4,
        "h_break": 0.02, "steady_speed": 1e-5, "steady_window": 1.0, "energy_rtol": 1e-3,
        "max_steps": 100_000, "checkpoint_every": 30.0, "snapshot_every": 50}

EULERIAN = MappingProxyType(dict(_RUN))
MIXED = MappingProxyType({**_RUN, "dt": 0.1, "t_end": 60.0, "rtol": None})
# the slender-jet (1D) level: method I's run, on more axial points (a column is a few unknowns)
SLENDER = MappingProxyType({**_RUN, "n_xi": 801})
EQUILIBRIUM = MappingProxyType({"eps": 0.05, "n_xi": 301, "n_eta": 11, "G_start": 100.0})
# the Fig. 3 material of the command line (a Python call is given its material)
MATERIAL = MappingProxyType({"G": 0.0119, "Oh": 0.79, "lam": "inf"})

# run options that :func:`jaxvisco.thread._threadrun.drive` holds for every method
DRIVE = MappingProxyType({k: _RUN[k] for k in ("steady_window", "energy_rtol", "max_steps")})

# how the axial points are placed (see jaxvisco.thread._mesh): fixed and uniform, moving for a
# pinching neck, or moving with the weights of a thinning thread and its corner
MESHES = ("fixed", "moving", "thinning")

# what method I may carry for a polymer (see jaxvisco.thread._eulerian.Scene)
POLYMER_FIELDS = ("auto", "labels", "conformation", "sqrt-conformation", "log-conformation")
