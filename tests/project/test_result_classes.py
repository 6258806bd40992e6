"""Result dataclasses that hold arrays compare by identity (``eq=False``): a generated ``==`` on
them would compare arrays element-wise and raise ("truth value of an array is ambiguous")."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import hybavg


def _dataclasses() -> list[type]:
    found: dict[str, type] = {}
    for info in pkgutil.walk_packages(hybavg.__path__, "hybavg."):
        if "._engine" in info.name or info.name.endswith("__main__"):  # kernels; the command line
            continue
        mod = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(mod, inspect.isclass):
            if dataclasses.is_dataclass(obj) and obj.__module__ == mod.__name__:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


def _holds_arrays(cls: type) -> bool:
    return any("ndarray" in str(f.type) or "np.array" in str(f.type) for f in dataclasses.fields(cls))


ARRAY_CLASSES = [c for c in _dataclasses() if _holds_arrays(c)]


def test_the_scan_finds_the_result_classes() -> None:
    names = {c.__name__ for c in ARRAY_CLASSES}
    assert {"FixedPoint", "HybridTrajectory", "AveragingReport", "SweepResult"} <= names


@pytest.mark.parametrize("cls", ARRAY_CLASSES, ids=[c.__qualname__ for c in ARRAY_CLASSES])
def test_array_holding_dataclasses_use_identity_equality(cls: type) -> None:
    assert not cls.__dataclass_params__.eq, f"{cls.__module__}.{cls.__qualname__}: use @dataclass(eq=False)"


def test_equality_of_a_fixed_point_does_not_raise() -> None:
    fp = hybavg.return_map("hopper").fixed_point()
    assert fp == fp and fp != hybavg.return_map("hopper").fixed_point()
    assert np.all(np.isfinite(fp.point))
