"""hybavg: the hybrid dynamical extension of averaging (De, Burden, Koditschek), as software.

- Model layer: :func:`hybrid_system`, :class:`HybridSystem`, :func:`load_model`, :func:`builtin_models`.
- Hybrid simulation with exact event handling: :func:`simulate` -> :class:`HybridTrajectory`.
- True return maps, fixed points and exact Jacobians: :func:`return_map` -> :class:`ReturnMap`.
- The averaging analysis (Def. 1, Thm. 1, Cor. 1): :func:`analyze` -> :class:`AveragingReport`, and
  prediction against truth over eps: :func:`compare` -> :class:`Comparison`.
- Parameter sweeps, truth against prediction at every grid point: :func:`sweep` -> :class:`SweepResult`,
  drawn by :func:`plot_sweep`.
"""

from __future__ import annotations

from . import errors as errors
from . import plotting as plotting
from .averaging import AveragingReport as AveragingReport
from .averaging import Comparison as Comparison
from .averaging import analyze as analyze
from .averaging import compare as compare
from .averaging import plot_comparison as plot_comparison
from .averaging import reduced_reset as reduced_reset
from .averaging import time_to_event as time_to_event
from .errors import HybavgError as HybavgError
from .errors import ModelError as ModelError
from .errors import ModelSyntaxError as ModelSyntaxError
from .model import Averaging as Averaging
from .model import Guard as Guard
from .model import HybridSystem as HybridSystem
from .model import Mode as Mode
from .model import hybrid_system as hybrid_system
from .modelfile import builtin_models as builtin_models
from .modelfile import load_model as load_model
from .plotting import plot_states as plot_states
from .plotting import plot_trajectory as plot_trajectory
from .return_map import BatchResult as BatchResult
from .return_map import FixedPoint as FixedPoint
from .return_map import FixedPointBatch as FixedPointBatch
from .return_map import ReturnMap as ReturnMap
from .return_map import ReturnMapResult as ReturnMapResult
from .return_map import Status as ReturnMapStatus
from .return_map import return_map as return_map
from .simulate import Event as Event
from .simulate import HybridTrajectory as HybridTrajectory
from .simulate import Status as Status
from .simulate import simulate as simulate
from .sweep import SweepPlot as SweepPlot
from .sweep import SweepResult as SweepResult
from .sweep import plot_sweep as plot_sweep
from .sweep import sweep as sweep

__version__ = "0.1.0"

__all__ = [
    "Averaging",
    "AveragingReport",
    "BatchResult",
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
    "Status",
    "SweepPlot",
    "SweepResult",
    "__version__",
    "analyze",
    "builtin_models",
    "compare",
    "errors",
    "hybrid_system",
    "load_model",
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
]
