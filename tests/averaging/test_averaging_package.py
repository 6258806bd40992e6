"""The averaging package's typed results: string-valued enums for status and verdict (JSON unchanged),
identity comparison of the result objects that hold arrays, and the public names at their old paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

import hybavg
from hybavg.averaging import ConditionStatus, Stability, analyze, compare


@pytest.fixture(scope="module")
def report() -> hybavg.AveragingReport:
    return analyze("hopper")


def test_status_and_verdict_are_enums_equal_to_their_strings(report) -> None:
    assert isinstance(report.verdict, Stability) and report.verdict is Stability.STABLE
    assert report.verdict == "stable" and f"{report.verdict}" == "stable" and str(report.verdict) == "stable"
    for c in report.conditions:
        assert isinstance(c.status, ConditionStatus)
        assert c.status == "pass" and f"{c.status:<6}|" == "pass  |"


def test_json_holds_plain_strings(report) -> None:
    d = report.to_dict()
    assert type(d["verdict"]) is str and d["verdict"] == "stable"
    assert {type(c["status"]) for c in d["conditions"]} == {str}
    # the text written is the plain value, not the enum's name
    text = json.dumps(d)
    assert '"verdict": "stable"' in text and "Stability" not in text and "ConditionStatus" not in text


def test_condition_given_a_string_holds_the_enum() -> None:
    c = hybavg.averaging.Condition("i", "fail", "x")
    assert c.status is ConditionStatus.FAIL
    with pytest.raises(ValueError):
        hybavg.averaging.Condition("i", "passed", "x")


def test_results_with_arrays_compare_by_identity(report) -> None:
    # == on dataclasses holding arrays used to raise (ambiguous truth value); now it is identity
    again = analyze("hopper")
    assert report == report and not (report == again)
    assert report.averaged_field != again.averaged_field
    cmp = compare("hopper", [0.5])
    assert cmp == cmp and np.all(cmp.error >= 0)


def test_public_names_at_the_old_paths() -> None:
    for name in ("AveragedField", "AveragingReport", "Comparison", "Condition", "OrthogonalReset", "analyze",
                 "compare", "plot_comparison", "reduced_reset", "time_to_event"):
        assert hasattr(hybavg.averaging, name), name
    assert hybavg.analyze is hybavg.averaging.analyze and hybavg.compare is hybavg.averaging.compare
