"""optimize: the CasADi world of crutchgait (symbolic dynamics, optimal control).

- :func:`model_functions` -- CasADi functions of a compiled MuJoCo model.
- :func:`solve`, :class:`SolveOptions`, :class:`Optimizer` -- predict a gait.
- :func:`solve_default` -- the documented continuation path to any case.
- :class:`Solution` -- the solution file format (``crutchenv.solution``).
"""

from crutchenv.solution import Solution

from .dynamics import ModelFunctions, model_functions
from .paths import solve_default
from .solve import Optimizer, SolveOptions, solve

__all__ = ["ModelFunctions", "model_functions", "Optimizer", "Solution", "SolveOptions",
           "solve", "solve_default"]
