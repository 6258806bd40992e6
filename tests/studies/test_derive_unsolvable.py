"""When SymPy has no method to solve what the derivation needs in closed form (it raises
NotImplementedError), the derivation says which equation and what to do, in one DerivationError.
SymPy's solve is made to raise for exactly that equation here, the rest of the derivation runs as it is."""

from __future__ import annotations

import importlib

import pytest
import sympy as sp

import hybavg
from hybavg.derive import derive
from hybavg.errors import DerivationError

derive_mod = importlib.import_module("hybavg.derive")


def _no_method_for(unknown: str, monkeypatch) -> None:
    real = sp.solve

    def solve(eqs, *args, **kw):
        syms = args[0] if args else kw.get("symbols")
        names = [str(u) for u in (syms if isinstance(syms, (list, tuple)) else [syms])]
        if names == [unknown]:
            raise NotImplementedError(f"no algorithm for {eqs}")
        return real(eqs, *args, **kw)

    monkeypatch.setattr(derive_mod.sp, "solve", solve)
    # derivations and fold plans are remembered per process: start from none, so that this one runs
    monkeypatch.setattr(derive_mod, "_DERIVATIONS", {})
    monkeypatch.setattr(derive_mod, "_PLANS", {})


def _rayleigh() -> hybavg.HybridSystem:
    return hybavg.hybrid_system(name="rayleigh", states=["x", "v"], params={"eps": 0.1},
                                flow={"x": "v", "v": "-x + eps*(v - v**3/3)"})


def test_a_slow_fixed_point_sympy_cannot_solve_is_asked_for_and_then_used(monkeypatch) -> None:
    _no_method_for("r", monkeypatch)
    with pytest.raises(DerivationError, match=r"has 0 solutions with r > 0.*give fixed_point="):
        derive(_rayleigh(), coordinate="x", convention="cos", amplitude="r")
    d = derive(_rayleigh(), coordinate="x", convention="cos", amplitude="r", fixed_point={"r": 2})
    assert d.system.averaging.fixed_point["r"] == 2      # the limit cycle r* = 2 of <r'> = eps (r/2 - r^3/8)


def test_a_guard_sympy_cannot_solve_for_the_phase_names_itself(monkeypatch) -> None:
    _no_method_for("psi", monkeypatch)
    with pytest.raises(DerivationError, match=r"no closed-form solution for psi \(SymPy has no method"):
        derive("hopper-physical", "stance", "z0 - z")
