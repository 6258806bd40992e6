"""Section coordinates are called ``point`` in the return-map API; the paper's name ``x2`` stays as an
alias of the same array."""

import numpy as np

import hybavg


def test_point_value_and_their_aliases():
    P = hybavg.return_map("hopper")
    a_star = P.default_guess()
    res = P.evaluate(point=1.1 * a_star)
    assert res.success
    assert np.array_equal(res.point, 1.1 * a_star)
    assert np.array_equal(res.value, P(point=1.1 * a_star))
    with_jac = P.evaluate(point=1.1 * a_star, jacobian=True)  # the variational equation is error-controlled too
    assert np.array_equal(with_jac.jacobian, P.jacobian(point=1.1 * a_star))
    assert res.x2 is res.point and res.x2_next is res.value
    fp = P.fixed_point()
    assert fp.x2 is fp.point and fp.as_dict() == {"a": float(fp.point[0])}
    fb = P.fixed_point_batch(np.array([[0.9], [1.1]]) * a_star, workers=1)
    assert fb.x2 is fb.points and np.array_equal(fb.points[0], P.fixed_point(0.9 * a_star).point)
