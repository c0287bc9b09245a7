"""optimize: the CasADi world of crutchgait (symbolic dynamics, optimal control).

- :func:`model_functions` -- CasADi functions of a compiled MuJoCo model.
"""

from .dynamics import ModelFunctions, model_functions

__all__ = ["ModelFunctions", "model_functions"]
