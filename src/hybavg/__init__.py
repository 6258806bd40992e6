"""hybavg: the hybrid dynamical extension of averaging (De, Burden, Koditschek), as software.

Model layer: :func:`hybrid_system`, :class:`HybridSystem`, :func:`load_model`.
"""

from __future__ import annotations

from . import errors as errors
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

__version__ = "0.1.0"
