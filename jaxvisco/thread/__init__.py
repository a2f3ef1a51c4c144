"""The capillary thread: the shared axisymmetric geometry (``_axisym``), the elastic
equilibrium (Lagrangian), method I (Eulerian, ``_eulerian``), method II (mixed
Euler-Lagrange, ``_mixed``) and the slender-jet level (1D, ``_slender``), their run driver
(``_threadrun``) and figures (``_plots``).
It builds on :mod:`jaxvisco.solver` and :mod:`jaxvisco.materials`; no method imports
another."""

from ._axisym import Thread as Thread
from ._equilibrium import Continuation as Continuation
from ._equilibrium import EquilibriumState as EquilibriumState
from ._equilibrium import elastic_equilibrium as elastic_equilibrium
from ._equilibrium import shear_modulus as shear_modulus
from ._eulerian import Collapse as Collapse
from ._eulerian import Scene as Scene
from ._eulerian import ThreadState as ThreadState
from ._eulerian import collapse as collapse
from ._eulerian import collapse_fixed as collapse_fixed
from ._mesh import MovingMesh as MovingMesh
from ._mixed import MixedScene as MixedScene
from ._mixed import MixedState as MixedState
from ._mixed import collapse_mixed as collapse_mixed
from ._mixed import collapse_mixed_fixed as collapse_mixed_fixed
from ._slender import SlenderScene as SlenderScene
from ._slender import SlenderState as SlenderState
from ._slender import collapse_slender as collapse_slender
from ._slender import collapse_slender_batch as collapse_slender_batch
from ._slender import collapse_slender_fixed as collapse_slender_fixed
