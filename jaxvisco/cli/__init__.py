"""The ``jaxvisco`` command line over both halves: ``rheometry`` (the tour), ``fit``
(``_fit``), ``equilibrium`` and ``collapse`` (``_main``); shared helpers in ``_util``."""

from ._main import main as main
