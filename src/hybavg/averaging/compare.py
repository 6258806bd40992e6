"""Thm. 1's prediction against the true return map over eps: :func:`compare`, :func:`plot_comparison`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import AnalysisError, ParameterError
from ..model import HybridSystem
from .analysis import analyze, folded_true_map
from .folded import NumericallyFoldedModel
from .numerics import _prepare, _x2_star
from .results import Comparison
from .truemap import TrueMap, _eig_distance, _true_fixed_point

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def compare(model: HybridSystem | str | NumericallyFoldedModel, eps_values: Sequence[float], *,
            true_map: TrueMap | None = None, fit_max_eps: float | None = None) -> Comparison:
    """Thm. 1's predicted eigenvalues against the true return map's, at each eps.

    Parameters
    ----------
    model : HybridSystem, str or NumericallyFoldedModel
        An averageable model (a numerically folded one: :class:`~hybavg.averaging.NumericallyFoldedModel`).
    eps_values : sequence of float
        Values of the eps parameter (positive).
    true_map : callable, optional
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)``; default: the fixed point of
        ``hybavg.return_map(system)`` where its reset-image section applies, else hybavg's own SciPy
        reference (for a numerically folded model: its own ``true_map``, else the SciPy reference
        with the numeric reset).
    fit_max_eps : float, optional
        Fit the slope only over the points with eps <= fit_max_eps (default: all points).

    Returns
    -------
    Comparison
        ``error[k]`` = max |lambda_true - lambda_pred| (eigenvalues matched optimally) and the slope of
        log(error) against log(eps) fitted over the points with error > 0 (and eps <= fit_max_eps);
        theory (Thm. 1): 2.
    """
    folded: NumericallyFoldedModel | None = None
    base: HybridSystem | str
    if isinstance(model, NumericallyFoldedModel):
        folded, base = model, model.system
    else:
        base = model
    system = _prepare(base, None)
    eps_arr = np.asarray([float(e) for e in eps_values], dtype=float)
    if eps_arr.size == 0 or not np.all(np.isfinite(eps_arr)) or np.any(eps_arr <= 0):
        raise ParameterError(f"eps values must be positive and finite, got {list(eps_values)}")
    method = "user-supplied true map" if true_map is not None else ""
    if true_map is None and folded is not None:
        true_map, method = folded_true_map(folded)
    trues, preds, fps, errs = [], [], [], []
    reports = []
    for e in eps_arr:
        rep = analyze(system if folded is None else folded, eps=float(e))
        reports.append(rep)
        if rep.predicted_eigenvalues is None:
            raise AnalysisError(f"no prediction for {system.name!r}: {rep.reason}")
        sys_e = system.with_params(**{system.averaging.eps: float(e)})  # type: ignore[union-attr]
        guess = _x2_star(sys_e)
        if true_map is not None:
            x2f, J = true_map(sys_e, guess)
        else:
            x2f, J, method = _true_fixed_point(sys_e, guess)
        t = np.linalg.eigvals(np.atleast_2d(J))
        trues.append(t)
        preds.append(rep.predicted_eigenvalues)
        fps.append(np.asarray(x2f, dtype=float))
        errs.append(_eig_distance(t, rep.predicted_eigenvalues))
    err = np.array(errs)
    first = reports[int(np.argmin(eps_arr))]
    return Comparison(model=system.name, eps=eps_arr, true_eigenvalues=tuple(trues),
                      predicted_eigenvalues=tuple(preds), error=err, slope=_slope(eps_arr, err, fit_max_eps),
                      true_fixed_points=tuple(fps), method=method, averageable=first.averageable,
                      verdict=first.verdict)


def _slope(eps_arr: np.ndarray, err: np.ndarray, fit_max_eps: float | None) -> float | None:
    """Slope of log(error) against log(eps) over the points with error > 0 (and eps <= fit_max_eps):
    the least-squares line's, cov(x, y) / var(x) with NumPy's covariance, the arithmetic of
    ``scipy.stats.linregress(x, y).slope`` (whose import, about a second, is not needed for it)."""
    good = (err > 0) & np.isfinite(err)
    if fit_max_eps is not None:
        good &= eps_arr <= float(fit_max_eps)
    if np.unique(eps_arr[good]).size < 2:  # a line needs two distinct eps (repeated values are allowed)
        return None
    ssxm, ssxym = np.cov(np.log(eps_arr[good]), np.log(err[good]), bias=True).flat[:2]
    return float(ssxym / ssxm)


def plot_comparison(result: Comparison, *, ax: Axes | None = None, **line_kw: Any) -> Axes:
    """Log-log plot of the prediction error against eps, with a slope-2 guide (Thm. 1: O(eps^2)).

    Parameters
    ----------
    result : Comparison
        From :func:`compare`.
    ax : matplotlib Axes, optional
        Where to draw (default: the current Axes).
    **line_kw
        Passed to ``ax.loglog`` for the error line.

    Returns
    -------
    Axes
        The Axes drawn on (``plt.show()`` is never called).
    """
    import matplotlib.pyplot as plt

    ax = plt.gca() if ax is None else ax
    eps, err = result.eps, result.error
    ok = (err > 0) & np.isfinite(err)
    kw = {"marker": "o", "label": r"$\max|\lambda_{true}-\lambda_{pred}|$"}
    kw.update(line_kw)
    ax.loglog(eps[ok], err[ok], **kw)
    if np.any(ok):
        e0, r0 = eps[ok][0], err[ok][0]
        guide = r0 * (eps[ok] / e0) ** 2
        ax.loglog(eps[ok], guide, ls="--", color="gray", label=r"slope 2 ($O(\varepsilon^2)$)")
    title = result.model if result.slope is None else f"{result.model}: fitted slope {result.slope:.3f}"
    if not result.averageable:
        title += "\nDef. 1 fails: Thm. 1 does not apply (no guarantee)"
    ax.set(xlabel=r"$\varepsilon$", ylabel="eigenvalue error", title=title)
    ax.legend()
    return ax
