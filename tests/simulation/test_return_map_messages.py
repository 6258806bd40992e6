"""The return map's argument errors name what is wrong, and a unit multiplier is not stable (written
against survivors of a mutation run, docs/testing.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hybavg
from hybavg.errors import ReturnMapError


@pytest.fixture(scope="module")
def P() -> hybavg.return_map.ReturnMap:
    return hybavg.return_map("hopper")


def test_point_given_as_a_mapping_names_missing_and_unknown_coordinates(P) -> None:
    with pytest.raises(ReturnMapError, match=r"point must give the section coordinates \['a'\]; missing \['a'\]$"):
        P({})
    with pytest.raises(ReturnMapError, match=r"; unknown \['zz'\]$"):
        P({"a": 0.05, "zz": 1.0})
    with pytest.raises(ReturnMapError, match=r"missing \['a'\]; unknown \['b'\]$"):
        P({"b": 0.05})


def test_point_of_the_wrong_shape_or_not_finite(P) -> None:
    with pytest.raises(ReturnMapError, match=r"^point must have shape \(1,\) \(coordinates a\), got \(2,\)$"):
        P([0.05, 0.06])
    with pytest.raises(ReturnMapError, match=r"^point must be finite, got \[nan\]$"):
        P([float("nan")])
    with pytest.raises(ReturnMapError, match=r"^point must be finite, got \[inf\]$"):
        P(np.array([np.inf]))


def test_a_failed_evaluation_says_where_and_why(P) -> None:
    short = hybavg.return_map("hopper", max_time=1e-3)
    with pytest.raises(hybavg.errors.SectionNotReachedError, match=r"not reached within max_time"):
        short([0.05])


def test_a_unit_multiplier_is_not_stable(P) -> None:
    fp = P.fixed_point()
    assert fp.stable
    on_circle = dataclasses.replace(fp, eigenvalues=np.array([complex(1.0, 0.0)]))
    assert on_circle.spectral_radius == 1.0 and not on_circle.stable
    assert on_circle.to_dict()["stable"] is False


def test_batch_success_is_true_only_when_every_point_succeeded(P) -> None:
    assert P.batch(np.array([[0.05], [0.04]]), workers=1).success is True
    res = hybavg.return_map("hopper", max_time=1e-3).batch(np.array([[0.05], [0.04]]), workers=1)
    assert res.success is False and res.ok.tolist() == [False, False]
