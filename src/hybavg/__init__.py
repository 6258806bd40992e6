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

import logging as _logging

from . import errors as errors
from . import plotting as plotting
from .averaged import AveragedSystem as AveragedSystem
from .averaged import AveragedTrajectory as AveragedTrajectory
from .averaged import averaged_system as averaged_system
from .averaging import AveragingReport as AveragingReport
from .averaging import Comparison as Comparison
from .averaging import analyze as analyze
from .averaging import compare as compare
from .averaging import plot_comparison as plot_comparison
from .averaging import reduced_reset as reduced_reset
from .averaging import time_to_event as time_to_event
from .continuation import Branch as Branch
from .continuation import continuation as continuation
from .continuation import validity_range as validity_range
from .derive import derive as derive
from .derive import fold_modes as fold_modes
from .derive import oscillator_form as oscillator_form
from .errors import HybavgError as HybavgError
from .errors import ModelError as ModelError
from .errors import ModelSyntaxError as ModelSyntaxError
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
