"""FixedPoint.to_dict is strict JSON: a quantity that is not finite is null, with the reason."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import hybavg


@pytest.fixture(scope="module")
def fp() -> hybavg.return_map.FixedPoint:
    return hybavg.return_map("hopper").fixed_point()


def test_finite_fixed_point_has_no_non_finite_entry(fp) -> None:
    d = fp.to_dict()
    json.dumps(d, allow_nan=False)
    assert "non_finite" not in d and d["status"] == "OK"
    assert d["residual"] == float(fp.residual) and d["jacobian"][0][0] == float(fp.jacobian[0, 0])


def test_non_finite_values_become_null_with_the_reason(fp) -> None:
    bad = dataclasses.replace(fp, jacobian=np.array([[np.inf]]), eigenvalues=np.array([complex(np.nan, 0.0)]),
                              residual=float("nan"), flow_time=-np.inf)
    d = bad.to_dict()
    text = json.dumps(d, allow_nan=False)   # would raise on NaN / Infinity
    assert "NaN" not in text and "Infinity" not in text
    assert d["jacobian"] == [[None]] and d["residual"] is None and d["flow_time"] is None
    assert d["eigenvalues"] == [[None, 0.0]] and d["spectral_radius"] is None
    assert d["non_finite"] == {"jacobian[0][0]": "inf", "eigenvalues[0][0]": "nan", "spectral_radius": "nan",
                               "flow_time": "-inf", "residual": "nan"}
    assert d["stable"] is False
