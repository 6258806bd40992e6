"""Linear-algebra tests of Def. 1(vi), Cor. 1's certificate and the leading-order stability verdict.

Everything here works on numbers (NumPy arrays): ``S0``, ``S1`` (Def. 1(vi), eq. (7) (DRtaylor)),
``Df_bar`` (the Jacobian of eq. (6) (AveragedSystem) at x2*) and the phase period ``x1*``. Rank questions are
answered with singular values against a stated tolerance, never with ``det == 0``.

Notation: DP_bar = DR_bar(x2*) (I + eps x1* Df_bar(x2*)) (Thm. 1) = S0 + eps A1 + O(eps^2) with
A1 = S1 + x1* S0 Df_bar (eq. (19) (retMapJac1)). When S0 is orthogonal, DP_bar = S0 (I + eps W) + O(eps^2)
with W = S0^T S1 + x1* Df_bar, because S0^{-1} = S0^T (proof of Cor. 1). Def. "orthogonal reset"
prints W = S0 S1 + x1* Df_bar, which is the same only when S0^2 = I; we use S0^T (docs/paper-notes.md#3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Relative tolerance of the singular-value and eigenvalue tests.
RTOL = 1e-9


def _scale(*mats: np.ndarray) -> float:
    return max([1.0] + [float(np.linalg.norm(m, 2)) for m in mats if np.size(m)])


def smallest_singular_value(m: np.ndarray) -> float:
    """sigma_min(m) (0 for an empty matrix)."""
    if m.size == 0:
        return 0.0
    return float(np.linalg.svd(np.atleast_2d(m), compute_uv=False)[-1])


def invertibility(m: np.ndarray, rtol: float = RTOL) -> tuple[bool, float, float]:
    """(invertible, sigma_min, tol) with tol = rtol * max(1, ||m||_2)."""
    tol = rtol * _scale(m)
    s = smallest_singular_value(m)
    return s > tol, s, tol


def _rank(m: np.ndarray, tol: float) -> int:
    if m.size == 0:
        return 0
    return int(np.sum(np.linalg.svd(m, compute_uv=False) > tol))


def unit_eigenvalue_blocks(S0: np.ndarray, rtol: float = RTOL) -> tuple[bool, int, int, float]:
    """Def. 1(vi)(b): do the unit eigenvalues of S0 have diagonal Jordan blocks?

    Returns (ok, algebraic multiplicity of 1, geometric multiplicity of 1, tol). The algebraic
    multiplicity counts eigenvalues within sqrt(tol) of 1 (a Jordan block of size k splits its
    eigenvalue by about machine-epsilon^(1/k)); the geometric one is n - rank(S0 - I), the rank taken
    with singular values above tol.
    """
    n = S0.shape[0]
    tol = rtol * _scale(S0)
    eig = np.linalg.eigvals(S0)
    alg = int(np.sum(np.abs(eig - 1.0) <= max(np.sqrt(tol), 1e-6)))
    geo = n - _rank(S0 - np.eye(n), tol)
    return alg == geo, alg, geo, tol


def orthogonality_defect(S0: np.ndarray) -> float:
    """||S0^T S0 - I||_2."""
    return float(np.linalg.norm(S0.T @ S0 - np.eye(S0.shape[0]), 2))


def is_orthogonal(S0: np.ndarray, rtol: float = RTOL) -> tuple[bool, float, float]:
    """(orthogonal, ||S0^T S0 - I||, tol)."""
    tol = rtol * _scale(S0)
    d = orthogonality_defect(S0)
    return d <= tol, d, tol


def W_matrix(S0: np.ndarray, S1: np.ndarray, Df_bar: np.ndarray, x1s: float) -> np.ndarray:
    """W = S0^T S1 + x1* Df_bar (proof of Cor. 1; the printed Def. "orthogonal reset" has S0 S1)."""
    return S0.T @ S1 + x1s * Df_bar


def W_printed(S0: np.ndarray, S1: np.ndarray, Df_bar: np.ndarray, x1s: float) -> np.ndarray:
    """The paper's printed W = S0 S1 + x1* Df_bar (kept for display only; see docs/paper-notes.md#3)."""
    return S0 @ S1 + x1s * Df_bar


def negative_definite(W: np.ndarray, rtol: float = RTOL) -> tuple[bool, np.ndarray, float]:
    """Cor. 1's certificate: is W + W^T negative definite? Returns (ok, eig(W + W^T), tol)."""
    sym = W + W.T
    tol = rtol * _scale(W)
    ev = np.linalg.eigvalsh(sym)
    return bool(np.all(ev < -tol)), ev, tol


def _clusters(values: np.ndarray, tol: float) -> list[list[int]]:
    groups: list[list[int]] = []
    for i, v in enumerate(values):
        for g in groups:
            if abs(values[g[0]] - v) <= tol:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def _null_space(m: np.ndarray, dim: int) -> np.ndarray:
    _, _, vh = np.linalg.svd(m)
    return vh[-dim:].conj().T


@dataclass(frozen=True)
class Verdict:
    """Leading-order (eps -> 0) stability verdict of Thm. 1 / Cor. 1."""

    verdict: str            # 'stable' | 'unstable' | 'inconclusive'
    reason: str
    rule: str               # which rule decided: 'hypothesis', 'S0', 'orthogonal', 'general'
    rates: tuple[float, ...] = ()   # first-order growth rates of |lambda| (per unit eps), when used


def leading_order_verdict(S0: np.ndarray, S1: np.ndarray, Df_bar: np.ndarray, x1s: float,
                          rtol: float = RTOL) -> Verdict:
    """Decide stability for eps small enough, from S0, S1, Df_bar and x1* (not from DP_bar at one eps).

    Rules, in order:

    1. An eigenvalue of S0 outside the unit circle: ``unstable``; all inside: ``stable``.
    2. S0 orthogonal: DP_bar = S0 (I + eps W) + O(eps^2). On each eigenspace of S0 (eigenvalue mu,
       orthonormal basis U) the eigenvalues are mu (1 + eps nu) + O(eps^2) with nu the eigenvalues of
       U^H W U, so |lambda| = 1 + eps Re(nu) + O(eps^2). All Re(nu) < 0: ``stable``; any > 0:
       ``unstable``; otherwise ``inconclusive``.
    3. Otherwise (eigenvalues on the unit circle, S0 not orthogonal): first-order perturbation of a
       semisimple eigenvalue mu of S0 = X diag(mu) X^{-1} under eps A1, A1 = S1 + x1* S0 Df_bar:
       lambda = mu + eps nu, nu eigenvalues of (X^{-1} A1 X) restricted to mu's eigenvectors;
       |lambda| = 1 + eps Re(conj(mu) nu) + O(eps^2).
    """
    n = S0.shape[0]
    if n == 0:
        return Verdict("inconclusive", "there are no slow states", "S0")
    tol = rtol * _scale(S0)
    mu = np.linalg.eigvals(S0)
    off = np.abs(mu) - 1.0
    if np.any(off > tol):
        bad = ", ".join(f"{abs(m):.6g}" for m in mu[off > tol])
        return Verdict("unstable", f"S0 has an eigenvalue outside the unit circle (|mu| = {bad}); for eps "
                       "small enough the reset's leading order decides (Thm. 1)", "S0")
    if np.all(off < -tol):
        return Verdict("stable", "every eigenvalue of S0 lies inside the unit circle (max |mu| = "
                       f"{np.max(np.abs(mu)):.6g}); for eps small enough the reset's leading order decides "
                       "(Thm. 1)", "S0")
    on = np.flatnonzero(np.abs(off) <= tol)
    ortho, _, _ = is_orthogonal(S0, rtol)
    rates: list[float] = []
    if ortho:
        W = W_matrix(S0, S1, Df_bar, x1s)
        wtol = rtol * _scale(W)
        for group in _clusters(mu, np.sqrt(tol)):
            m0 = complex(np.mean(mu[group]))
            U = _null_space(S0 - m0 * np.eye(n), len(group))
            nu = np.linalg.eigvals(U.conj().T @ W @ U)
            rates.extend(float(r) for r in nu.real)
        rule = "orthogonal"
        how = ("S0 is orthogonal, so DP_bar = S0 (I + eps W) + O(eps^2) and on each eigenspace of S0 "
               "|lambda| = 1 + eps Re(nu) + O(eps^2), nu the eigenvalues of W compressed to it "
               "(W = S0^T S1 + x1* Df_bar)")
    else:
        A1 = S1 + x1s * S0 @ Df_bar
        wtol = rtol * _scale(A1)
        w, X = np.linalg.eig(S0)
        if np.linalg.cond(X) > 1e8:
            return Verdict("inconclusive", "S0 is not orthogonal and not diagonalisable on the unit circle; "
                           "first-order perturbation theory of semisimple eigenvalues does not apply",
                           "general")
        Y = np.linalg.inv(X)
        for group in _clusters(w[on], np.sqrt(tol)):
            idx = on[group]
            m0 = complex(np.mean(w[idx]))
            nu = np.linalg.eigvals(Y[idx, :] @ A1 @ X[:, idx])
            rates.extend(float((np.conj(m0) * v).real) for v in nu)
        rule = "general"
        how = ("S0 is not orthogonal; first-order perturbation of DP_bar = S0 + eps A1 "
               "(A1 = S1 + x1* S0 Df_bar) at S0's eigenvalues mu on the unit circle gives "
               "|lambda| = 1 + eps Re(conj(mu) nu) + O(eps^2)")
    r = np.array(rates)
    shown = ", ".join(f"{v:.6g}" for v in r)
    if np.all(r < -wtol):
        return Verdict("stable", f"{how}; every rate is negative ({shown})", rule, tuple(rates))
    if np.any(r > wtol):
        return Verdict("unstable", f"{how}; a rate is positive ({shown})", rule, tuple(rates))
    return Verdict("inconclusive", f"{how}; a rate is zero to tolerance {wtol:.3g} ({shown}), so the "
                   "first order does not decide", rule, tuple(rates))
