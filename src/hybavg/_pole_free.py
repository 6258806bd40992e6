"""The pole-free multiple of a guard with trigonometric poles: what the engine searches for events.

A guard such as the hopper's gamma = omega tan(psi) - eps (k/a - beta) (eq. (29), vertHopGuard) has
poles where cos psi = 0, and its ``where`` region pi/2 < psi < 3 pi/2 picks the branch between two of
them. The engine finds events by sign changes of gamma along each step, and a pole is a sign change
too: it must tell the pole from a root (the step across the pole's dense output, step caps on the
reciprocal, guard samples near the pole), and libm's tan cannot share the flow's sin and cos. On the
guard's region, though, gamma has no pole at all, so the engine may search a multiple without poles.

Derivation. Write each tan u as sin u / cos u, sec u as 1 / cos u, cot u as cos u / sin u and csc u
as 1 / sin u, and gamma = num / den over one denominator. Let P be the product of den's factors that
are these cos u and sin u (with their powers) and Q = den / P the rest (a state such as 1/a that
gamma divides by stays as it is). Then N = num / Q = P gamma has no trigonometric pole. When every
such u is c x_j + b (numbers c != 0, b) and the region bounds x_j to an interval (lo, hi) (margins
alpha x_j + beta > 0 with numbers alpha, beta) on which no cos u (sin u) vanishes, P is continuous
and never zero on the region, so it has one sign s there, and

    gamma_e = s N = s P gamma

has the sign of gamma at every point of the region: the same roots, the same sign changes in the
same directions, the same turns towards zero. Outside the region the guard is inactive (the engine
checks the region at every root it locates and at a start on the guard), so events of gamma_e are
events of gamma, and the guard's direction carries over unchanged. At a root the event-time
gradient of the saltation (eq. (3), gradTTI), Dgamma / (Dgamma . F), is the same for both:
D gamma_e = s (P D gamma + gamma D P) = s P D gamma there, and the factor s P cancels. The event
states are the same points, found by a root search on another function: they agree to the
tolerance, not bit for bit.

A guard for which any of this cannot be shown (a u that is not affine in one state, a bound with a
parameter, a zero of P inside the region, a pole left inside another function) is left as it is,
and the engine's pole handling takes it.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy as sp

__all__ = ["pole_free_guard"]

# tan u = sin u / cos u, sec u = 1 / cos u, cot u = cos u / sin u, csc u = 1 / sin u
_REWRITE = {sp.tan: (sp.sin, sp.cos), sp.sec: (None, sp.cos), sp.cot: (sp.cos, sp.sin), sp.csc: (None, sp.sin)}


def _affine(u: sp.Basic, xs: Sequence[sp.Symbol]) -> tuple[sp.Symbol, sp.Basic, sp.Basic] | None:
    """(x_j, c, b) when u = c x_j + b with numbers c != 0 and b, else None."""
    free = u.free_symbols
    if len(free) != 1:
        return None
    (x,) = free
    if x not in xs:
        return None
    c = sp.diff(u, x)
    if not (c.is_number and c.is_nonzero):  # a derivative free of x: u is affine in x
        return None
    b = sp.expand(u - c * x)
    return (x, c, b) if b.is_number else None


def _interval(x: sp.Symbol, margins: Sequence[sp.Basic]) -> tuple[sp.Basic, sp.Basic] | None:
    """The interval (lo, hi) of x that the margins (each > 0 on the region) bound it to, from those
    that are alpha x + beta with numbers alpha != 0 and beta; None unless both ends are bounded."""
    lo: sp.Basic = -sp.oo
    hi: sp.Basic = sp.oo
    for m in margins:
        if m.free_symbols != {x}:
            continue
        alpha = sp.diff(m, x)
        beta = sp.expand(m - alpha * x)
        if not (alpha.is_number and alpha.is_nonzero and beta.is_number):
            continue
        end = -beta / alpha
        if alpha.is_positive:
            lo = end if (end - lo).is_positive or lo == -sp.oo else lo
        else:
            hi = end if (hi - end).is_positive or hi == sp.oo else hi
    if lo == -sp.oo or hi == sp.oo or not (hi - lo).is_positive:
        return None
    return lo, hi


def _zero_free(base: sp.Basic, c: sp.Basic, b: sp.Basic, lo: sp.Basic, hi: sp.Basic) -> bool:
    """No zero of base = cos(c x + b) or sin(c x + b) for x in the open interval (lo, hi)."""
    ends = sorted((c * lo + b, c * hi + b), key=lambda v: float(v))
    u_lo, u_hi = ends
    shift = sp.pi / 2 if base.func is sp.cos else sp.Integer(0)  # zeros of cos: pi/2 + n pi; sin: n pi
    n = sp.ceiling((u_lo - shift) / sp.pi)
    first = shift + n * sp.pi
    if not (first - u_lo).is_positive:  # u_lo is itself a zero: the next one is the first inside
        first += sp.pi
    return bool((first - u_hi).is_nonnegative)


def pole_free_guard(expr: sp.Basic, margins: Sequence[sp.Basic], xs: Sequence[sp.Symbol]
                    ) -> tuple[sp.Basic, sp.Basic] | None:
    """(gamma_e, P) for a guard ``expr`` in the states ``xs`` whose region is where every one of
    ``margins`` is positive, with gamma_e = s P gamma as in the module's docstring (s = sign of P on
    the region); None when the guard has no trigonometric pole or the conditions cannot be shown."""
    funcs = expr.atoms(*_REWRITE)
    if not funcs:
        return None
    rep: dict[sp.Basic, sp.Basic] = {}
    bases: dict[sp.Basic, tuple[sp.Symbol, sp.Basic, sp.Basic]] = {}
    for f in funcs:
        u = f.args[0]
        lin = _affine(u, xs)
        if lin is None:
            return None
        top, bottom = _REWRITE[f.func]
        den = bottom(u)
        rep[f] = (top(u) if top is not None else sp.Integer(1)) / den
        bases[den] = lin
    num, den = sp.fraction(sp.together(expr.xreplace(rep)))
    P: sp.Basic = sp.Integer(1)
    Q: sp.Basic = sp.Integer(1)
    for factor in sp.Mul.make_args(den):
        base, _power = factor.as_base_exp()
        if base in bases:
            P *= factor
        else:
            Q *= factor
    if P == 1:
        return None
    gamma_e = num / Q
    # every trigonometric pole is gone: no tan, sec, cot, csc and no negative power of a cos u, sin u
    if gamma_e.atoms(*_REWRITE) or any(p.base in bases and p.exp.is_negative for p in gamma_e.atoms(sp.Pow)):
        return None
    mid = {}
    for base, (x, c, b) in bases.items():
        iv = _interval(x, margins)
        if iv is None or not _zero_free(base, c, b, *iv):
            return None
        mid[x] = (iv[0] + iv[1]) / 2
    s = sp.sign(float(P.xreplace(mid)))
    if s == 0:  # cannot happen: P has no zero on the region
        return None
    return sp.Integer(s) * gamma_e, P
