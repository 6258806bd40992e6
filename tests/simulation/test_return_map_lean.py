"""P(x) and P.jacobian(x), the lean path: output arrays reused by the thread, the value returned a copy.
Same numbers as evaluate(), nothing shared between calls or threads, a failure leaves no trace."""

from __future__ import annotations

import concurrent.futures as cf

import numpy as np
import pytest

import hybavg


@pytest.fixture(scope="module")
def P() -> hybavg.ReturnMap:
    return hybavg.return_map("hopper")


def test_lean_values_are_evaluate_bit_for_bit_and_fresh(P) -> None:
    pts = [np.array([a]) for a in (0.03, 0.04, 0.05, 0.06)]
    for u in pts:
        # (with the Jacobian the step control also sees the variational matrix: other steps)
        assert np.array_equal(P(u), P.evaluate(u).value)
        assert np.array_equal(P.jacobian(u), P.evaluate(u, jacobian=True).jacobian)
    a, b = P(pts[0]), P(pts[1])
    assert a is not b and not np.shares_memory(a, b) and a[0] != b[0]
    a0 = a.copy()
    P(pts[2])                               # a later call does not change an earlier result
    assert np.array_equal(a, a0)
    J1, J2 = P.jacobian(pts[0]), P.jacobian(pts[0])
    assert J1.shape == (1, 1) and J1 is not J2 and not np.shares_memory(J1, J2)
    J1[0, 0] = 7.0
    assert P.jacobian(pts[0])[0, 0] == J2[0, 0] != 7.0


def test_a_failed_call_leaves_no_trace(P) -> None:
    short = hybavg.return_map("hopper", max_time=1e-3)
    good = P(np.array([0.05]))
    with pytest.raises(hybavg.errors.SectionNotReachedError):
        short(np.array([0.05]))
    with pytest.raises(hybavg.errors.SectionNotReachedError):
        short.jacobian(np.array([0.05]))
    assert np.array_equal(P(np.array([0.05])), good)


def test_maps_of_other_shapes_in_one_thread() -> None:
    """Two maps with other numbers of coordinates and states alternate in one thread."""
    Q = hybavg.return_map("hopper", section="liftoff")      # on the guard: coordinates all states but one
    P = hybavg.return_map("hopper")
    u, v = Q.default_guess(), P.default_guess()
    q, p = Q(u), P(v)
    assert q.shape == (Q.dimension,) and p.shape == (1,)
    for _ in range(3):
        assert np.array_equal(Q(u), q) and np.array_equal(P(v), p)
        assert np.array_equal(Q.jacobian(u), Q.evaluate(u, jacobian=True).jacobian)


def test_threads_evaluating_one_map_get_their_own_answers(P) -> None:
    pts = np.linspace(0.02, 0.08, 40)
    serial = [(P(np.array([a])), P.jacobian(np.array([a]))) for a in pts]
    with cf.ThreadPoolExecutor(4) as pool:
        par = list(pool.map(lambda a: (P(np.array([a])), P.jacobian(np.array([a]))), pts))
    for (s, sj), (t, tj) in zip(serial, par, strict=True):
        assert np.array_equal(s, t) and np.array_equal(sj, tj)


def test_bad_points_are_still_refused_before_the_kernel(P) -> None:
    with pytest.raises(hybavg.errors.ReturnMapError, match=r"^point must be finite, got \[nan\]$"):
        P(np.array([np.nan]))
    with pytest.raises(hybavg.errors.ReturnMapError, match=r"^point must have shape \(1,\)"):
        P.jacobian(np.zeros(2))
    ro = np.array([0.05])
    ro.flags.writeable = False                              # a read-only point is copied, not passed on
    assert np.array_equal(P(ro), P(np.array([0.05])))
    assert np.array_equal(P(np.array([0.05, 0.06])[::2]), P(np.array([0.05])))
