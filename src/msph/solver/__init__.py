"""The thermal-pyrolysis solver: PHYSICS.md §2-§8 on a particle lattice, in conservative form.

- :mod:`msph.solver.simulation`  the state and one time step (:class:`Simulation`, :class:`Rates`)
- :mod:`msph.solver.timestep`    the explicit time-step check (:class:`StabilityReport`)
- :mod:`msph.solver.diagnostics` probes, the history row and its energy ledger, output fields,
  the blow-up check (:data:`HISTORY_COLUMNS`, :class:`BlowUp`)
- :mod:`msph.solver.ablation`    the fronts held at T_abl, their energy account and the removal
"""

from .diagnostics import HISTORY_COLUMNS, BlowUp
from .simulation import Rates, Simulation
from .timestep import StabilityReport

__all__ = ["HISTORY_COLUMNS", "BlowUp", "Rates", "Simulation", "StabilityReport"]
