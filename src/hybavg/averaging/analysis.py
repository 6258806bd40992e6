"""The entry point of the analysis: :func:`analyze` (one mode, or a cycle of modes)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError
from ..model import HybridSystem
from .cycle import _analyze_cycle
from .folded import NumericallyFoldedModel
from .numerics import _prepare
from .results import AveragingReport
from .single import _analyze_one
from .truemap import TrueMap, _scipy_true_fixed_point


def analyze(model: HybridSystem | str | NumericallyFoldedModel, eps: float | None = None, *,
            guard: str | None = None, true_map: bool | TrueMap = False) -> AveragingReport:
    r"""Check Def. 1, build R_bar and DR_bar, expand in eps, and give Thm. 1's and Cor. 1's conclusions.

    Parameters
    ----------
    model : HybridSystem, str or NumericallyFoldedModel
        A model with averaging data (or a built-in name / model-file path), or a single-mode model
        whose reset is given numerically (:class:`~hybavg.averaging.NumericallyFoldedModel`, e.g.
        from :func:`hybavg.derive` when a mode had to be folded numerically; S0 and S1 then follow by
        :mod:`hybavg.averaging.numeric_reset`).
    eps : float, optional
        Value of the model's eps parameter (default: the model's own value).
    guard : str, optional
        The guard through x* (default: the only guard, or the one with gamma(x*) = 0).
    true_map : bool or callable
        Also evaluate the true return map at this eps and report its eigenvalues and the gap
        max |lambda_true - lambda_predicted| (see :func:`compare`). A callable
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` replaces the default
        (``hybavg.return_map``; for a numerically folded model its own ``true_map``, else the SciPy
        reference with the numeric reset).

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
    if isinstance(model, NumericallyFoldedModel):
        return _analyze_folded(model, eps, guard, true_map)
    prepared = _prepare(model, eps)
    _check_eps(prepared)
    # Non-finite values are detected and reported explicitly; NumPy's warnings about them are noise.
    with np.errstate(all="ignore"):
        if len(_prepare(model, None).modes) > 1:
            return _analyze_cycle(_prepare(model, eps), true_map=true_map)
        return _analyze_one(model, eps, guard, true_map)


def _check_eps(prepared: HybridSystem) -> None:
    eps_name = prepared.averaging.eps  # type: ignore[union-attr]
    eps_value = float(prepared.params[eps_name])
    if not (math.isfinite(eps_value) and eps_value >= 0):
        raise ParameterError(f"eps = {eps_value:g} (parameter {eps_name!r}): Def. 1 is stated for eps >= 0, so "
                             "the averaging theorem does not apply; give a non-negative eps")


def folded_true_map(folded: NumericallyFoldedModel) -> tuple[TrueMap, str]:
    """The true return map of a numerically folded model, and what computes it."""
    if folded.true_map is not None:
        return folded.true_map, folded.true_map_method or "the folded model's own true map"

    def scipy_reference(system: HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _scipy_true_fixed_point(system, guess, reset=folded.reset)
    return scipy_reference, "hybavg.averaging (SciPy reference, numeric reset)"


def _analyze_folded(folded: NumericallyFoldedModel, eps: float | None, guard: str | None,
                    true_map: bool | TrueMap) -> AveragingReport:
    system = _prepare(folded.system, eps)
    _check_eps(system)
    if true_map is True:
        true_map = folded_true_map(folded)[0]
    with np.errstate(all="ignore"):
        return _analyze_one(system, None, guard, true_map, reset=folded.reset)
