"""hybavg: the hybrid dynamical extension of averaging (De, Burden, Koditschek), as software.

- Model layer: :func:`hybrid_system`, :class:`HybridSystem`, :func:`load_model`, :func:`builtin_models`.
- Hybrid simulation with exact event handling: :func:`simulate` -> :class:`HybridTrajectory`.
- True return maps, fixed points and exact Jacobians: :func:`return_map` -> :class:`ReturnMap`.
- The averaging analysis (Def. 1, Thm. 1, Cor. 1): :func:`analyze` -> :class:`AveragingReport`, and
  prediction against truth over eps: :func:`compare` -> :class:`Comparison`.
- The averaged system (flow in phase time, P_bar = R_bar o Q_bar): :func:`averaged_system` ->
  :class:`AveragedSystem`.
- Continuation of the true fixed point in any parameter, with bifurcations and the validity range of
  Thm. 1's prediction: :func:`continuation` -> :class:`Branch`.
- From a physical model to the averageable form (phase-amplitude chart, mode folding):
  :func:`oscillator_form`, :func:`fold_modes`, :func:`derive`.
- Parameter sweeps, truth against prediction at every grid point: :func:`sweep` -> :class:`SweepResult`,
  drawn by :func:`plot_sweep`.
"""

from __future__ import annotations

import importlib as _importlib
import importlib.util as _importlib_util
import logging as _logging
import sys as _sys
import types as _types
from typing import TYPE_CHECKING

from . import errors as errors
from .errors import HybavgError as HybavgError
from .errors import ModelError as ModelError
from .errors import ModelSyntaxError as ModelSyntaxError

if TYPE_CHECKING:  # what the names are, for type checkers; at run time they are imported on first use
    from . import plotting as plotting
    from .averaged import AveragedSystem as AveragedSystem
    from .averaged import AveragedTrajectory as AveragedTrajectory
    from .averaged import averaged_system as averaged_system
    from .averaging import AveragingReport as AveragingReport
    from .averaging import Comparison as Comparison
    from .averaging import analyze as analyze
    from .averaging import plot_comparison as plot_comparison
    from .averaging import reduced_reset as reduced_reset
    from .averaging import time_to_event as time_to_event
    from .averaging.compare import compare as compare  # (not from .averaging: the submodule has the name too)
    from .continuation import Branch as Branch
    from .continuation import continuation as continuation
    from .continuation import validity_range as validity_range
    from .derive import derive as derive
    from .derive import fold_modes as fold_modes
    from .derive import oscillator_form as oscillator_form
    from .model import Averaging as Averaging
    from .model import Guard as Guard
    from .model import HybridSystem as HybridSystem
    from .model import Mode as Mode
    from .model import hybrid_system as hybrid_system
    from .model.files import builtin_models as builtin_models
    from .model.files import load_model as load_model
    from .plotting import plot_states as plot_states
    from .plotting import plot_trajectory as plot_trajectory
    from .return_map import BatchResult as BatchResult
    from .return_map import FixedPoint as FixedPoint
    from .return_map import FixedPointBatch as FixedPointBatch
    from .return_map import ReturnMap as ReturnMap
    from .return_map import ReturnMapResult as ReturnMapResult
    from .return_map import ReturnMapStatus as ReturnMapStatus
    from .return_map import return_map as return_map
    from .simulate import Event as Event
    from .simulate import HybridTrajectory as HybridTrajectory
    from .simulate import SimulationStatus as SimulationStatus
    from .simulate import simulate as simulate
    from .sweep import SweepPlot as SweepPlot
    from .sweep import SweepResult as SweepResult
    from .sweep import plot_sweep as plot_sweep
    from .sweep import sweep as sweep

__version__ = "0.1.0"

# Progress messages (compiles, report stages) go to the 'hybavg' logger at INFO; nothing is printed
# unless the application configures logging (the CLI prints them on stderr unless --quiet).
_logging.getLogger("hybavg").addHandler(_logging.NullHandler())

#: Public name -> the submodule that defines it. ``import hybavg`` imports none of them (nor SymPy,
#: Numba or matplotlib): each is imported on first access (PEP 562), so that a command or script
#: pays only for what it uses. ``from hybavg import X``, ``hybavg.X`` and ``dir(hybavg)`` work as if
#: everything had been imported.
_LAZY: dict[str, str] = {
    "plotting": ".plotting",
    "AveragedSystem": ".averaged",
    "AveragedTrajectory": ".averaged",
    "averaged_system": ".averaged",
    "AveragingReport": ".averaging",
    "Comparison": ".averaging",
    "analyze": ".averaging",
    "compare": ".averaging",
    "plot_comparison": ".averaging",
    "reduced_reset": ".averaging",
    "time_to_event": ".averaging",
    "Branch": ".continuation",
    "continuation": ".continuation",
    "validity_range": ".continuation",
    "derive": ".derive",
    "fold_modes": ".derive",
    "oscillator_form": ".derive",
    "Averaging": ".model",
    "Guard": ".model",
    "HybridSystem": ".model",
    "Mode": ".model",
    "hybrid_system": ".model",
    "builtin_models": ".model.files",
    "load_model": ".model.files",
    "plot_states": ".plotting",
    "plot_trajectory": ".plotting",
    "BatchResult": ".return_map",
    "FixedPoint": ".return_map",
    "FixedPointBatch": ".return_map",
    "ReturnMap": ".return_map",
    "ReturnMapResult": ".return_map",
    "ReturnMapStatus": ".return_map",
    "return_map": ".return_map",
    "Event": ".simulate",
    "HybridTrajectory": ".simulate",
    "SimulationStatus": ".simulate",
    "simulate": ".simulate",
    "SweepPlot": ".sweep",
    "SweepResult": ".sweep",
    "plot_sweep": ".sweep",
    "sweep": ".sweep",
}

#: Names that are both a submodule and the function it defines (``hybavg.simulate`` is the function,
#: as it was when the package imported everything eagerly; the module is ``sys.modules["hybavg.simulate"]``).
_SHADOWED = frozenset({"continuation", "derive", "return_map", "simulate", "sweep"})


class _Package(_types.ModuleType):
    """The package's module type: when the import system binds a submodule whose name is also the
    function it defines (``hybavg.simulate`` after ``import hybavg.simulate``), the package attribute
    becomes the function, not the module."""

    def __setattr__(self, name: str, value: object) -> None:
        if (name in _SHADOWED and isinstance(value, _types.ModuleType)
                and value.__name__ == f"{__name__}.{name}" and hasattr(value, name)):
            value = getattr(value, name)
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> object:
    """A public name, or a submodule (``hybavg.model``), imported on first access."""
    target = _LAZY.get(name)
    if target is not None:
        module = _importlib.import_module(target, __name__)
        value = module if module.__name__ == f"{__name__}.{name}" and name not in _SHADOWED else getattr(module, name)
    elif not name.startswith("__") and _importlib_util.find_spec(f"{__name__}.{name}") is not None:
        value = _importlib.import_module(f"{__name__}.{name}")  # a submodule: hybavg.model, hybavg.averaging
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "AveragedSystem",
    "AveragedTrajectory",
    "Averaging",
    "AveragingReport",
    "BatchResult",
    "Branch",
    "Comparison",
    "Event",
    "FixedPoint",
    "FixedPointBatch",
    "Guard",
    "HybavgError",
    "HybridSystem",
    "HybridTrajectory",
    "Mode",
    "ModelError",
    "ModelSyntaxError",
    "ReturnMap",
    "ReturnMapResult",
    "ReturnMapStatus",
    "SimulationStatus",
    "SweepPlot",
    "SweepResult",
    "__version__",
    "analyze",
    "averaged_system",
    "builtin_models",
    "compare",
    "continuation",
    "derive",
    "errors",
    "fold_modes",
    "hybrid_system",
    "load_model",
    "oscillator_form",
    "plot_comparison",
    "plot_states",
    "plot_sweep",
    "plot_trajectory",
    "plotting",
    "reduced_reset",
    "return_map",
    "simulate",
    "sweep",
    "time_to_event",
    "validity_range",
]
