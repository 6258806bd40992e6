"""The step shared by the single-mode and the cycle analysis: verdict, and the true map's eigenvalues.

:func:`def1_failure` turns failed hypotheses into the 'inconclusive' verdict with the reasons;
:func:`true_eigenvalues` evaluates the true return map (``analyze(..., true_map=...)``) and the gap
to the prediction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..model import HybridSystem
from .results import Condition, ConditionStatus, Stability
from .truemap import TrueMap, _eig_distance, _true_fixed_point


def def1_failure(conditions: Sequence[Condition]) -> tuple[Stability, str] | None:
    """('inconclusive', the failed hypotheses in words) when Def. 1 fails, else None."""
    failed = [c for c in conditions if c.status == ConditionStatus.FAIL]
    if not failed:
        return None
    return Stability.INCONCLUSIVE, ("Def. 1 fails, so Thm. 1 does not apply: "
                                    + "; ".join(f"({c.id.replace('_', ')(')}) {c.detail}" for c in failed))


def certificate(negdef: bool) -> str:
    """Cor. 1's certificate in words."""
    return f". Cor. 1's certificate W + W^T negative definite: {'yes' if negdef else 'no'}"


def true_eigenvalues(system: HybridSystem, x2s: np.ndarray, predicted: np.ndarray | None,
                     true_map: bool | TrueMap, wanted: bool) -> tuple[np.ndarray | None, float | None]:
    """Eigenvalues of the true return map's Jacobian at its fixed point near x2*, and the gap
    max |lambda_true - lambda_predicted| (None, None unless ``true_map`` is asked for and ``wanted``)."""
    if true_map is False or true_map is None or not wanted:
        return None, None
    if callable(true_map):
        _, J = true_map(system, x2s)
    else:
        _, J, _ = _true_fixed_point(system, x2s)
    eig = np.linalg.eigvals(np.atleast_2d(J))
    return eig, _eig_distance(eig, predicted)
