"""The entry point of the analysis: :func:`analyze` (one mode, or a cycle of modes)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from ..model import HybridSystem
from .cycle import _analyze_cycle
from .numerics import _prepare
from .results import AveragingReport
from .single import _analyze_one
from .truemap import TrueMap


def analyze(model: HybridSystem | str, eps: float | None = None, *, guard: str | None = None,
            true_map: bool | TrueMap = False) -> AveragingReport:
    r"""Check Def. 1, build R_bar and DR_bar, expand in eps, and give Thm. 1's and Cor. 1's conclusions.

    Parameters
    ----------
    model : HybridSystem or str
        A model with averaging data (or a built-in name / model-file path).
    eps : float, optional
        Value of the model's eps parameter (default: the model's own value).
    guard : str, optional
        The guard through x* (default: the only guard, or the one with gamma(x*) = 0).
    true_map : bool or callable
        Also evaluate the true return map at this eps and report its eigenvalues and the gap
        max |lambda_true - lambda_predicted| (see :func:`compare`). A callable
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` replaces the default
        (``hybavg.return_map``).

    Returns
    -------
    AveragingReport

    Raises
    ------
    NoAveragingDataError
        The model has no averaging data.
    UnsupportedModelError
        The model has several modes.
    ParameterError
        eps is negative (Def. 1 needs eps >= 0) or not finite.

    Notes
    -----
    Closed forms are computed with SymPy under a time budget (see :mod:`hybavg._symbolic`); where
    SymPy does not finish, numerics are used and ``averaged_field.method`` / ``taylor_method`` say so.
    The verdict is decided at leading order in eps (Thm. 1 is an eps -> 0 statement), never by
    comparing DP_bar's eigenvalues at the model's own eps with 1.

    Examples
    --------
    >>> import hybavg
    >>> rep = hybavg.analyze(hybavg.load_model("hopper"))
    >>> rep.verdict
    'stable'
    """
    prepared = _prepare(model, eps)
    eps_name = prepared.averaging.eps  # type: ignore[union-attr]
    eps_value = float(prepared.params[eps_name])
    if not (math.isfinite(eps_value) and eps_value >= 0):
        raise ParameterError(f"eps = {eps_value:g} (parameter {eps_name!r}): Def. 1 is stated for eps >= 0, so "
                             "the averaging theorem does not apply; give a non-negative eps")
    # Non-finite values are detected and reported explicitly; NumPy's warnings about them are noise.
    with np.errstate(all="ignore"):
        if len(_prepare(model, None).modes) > 1:
            return _analyze_cycle(_prepare(model, eps), true_map=true_map)
        return _analyze_one(model, eps, guard, true_map)
