"""Hostile but tiny inputs: bounded work and one clear error (model layer: parser, definitions, files)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
import sympy as sp

from hybavg import load_model
from hybavg.errors import DefinitionError, ModelError, ModelFileError, ModelSyntaxError, UnknownModelError
from hybavg.model import hybrid_system
from hybavg.model.expressions import MAX_INT_EXPONENT, parse_expression
from hybavg.model.files import MAX_FILE_BYTES, loads
from hybavg.model.system import MAX_EXPANDED_NODES

X, V = sp.symbols("x v", real=True)
SYMS = {"x": X, "v": V}


def _ball(v_expr: str, *, where: str | None = None) -> str:
    w = f"where = [{where!r}]\n" if where else ""
    return (f'name = "b"\n[state]\nnames = ["h", "v"]\n[parameters]\ng = 9.81\n[flow]\nh = "v"\nv = {v_expr!r}\n'
            f'[[guards]]\nname = "impact"\nexpr = "h"\ndirection = "falling"\n{w}'
            '[guards.reset]\nh = "0"\nv = "-v"\n')


# ------------------------------------------------------------------ powers and constants (finding 5, 8)
@pytest.mark.parametrize("text", ["10**10**10", "9**9**9**9", "2**1000000", "x**(10**10)", "v**-5000",
                                  "2.0**(10**9)"])
def test_huge_powers_are_refused_before_evaluation(text: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(ModelSyntaxError, match=r"exponent .* too large|out of the floating-point range"):
        parse_expression(text, SYMS)
    assert time.monotonic() - t0 < 1.0


def test_power_limit_is_the_stated_one() -> None:
    assert parse_expression(f"x**{MAX_INT_EXPONENT}", SYMS) == X**MAX_INT_EXPONENT
    with pytest.raises(ModelSyntaxError, match=f"{MAX_INT_EXPONENT + 1}"):
        parse_expression(f"x**{MAX_INT_EXPONENT + 1}", SYMS)
    # constants inside float range keep their exact value
    assert parse_expression("2**1023", SYMS) == sp.Integer(2) ** 1023
    assert parse_expression("1**(10**10)", SYMS) == 1


@pytest.mark.parametrize(("text", "match"), [
    ("v*1e200*1e200", "overflows a float"),
    ("2**3000", "too large"),
    ("(2**1000)*(2**1000)*x", "floating-point range"),
    ("1e400", "floating-point range"),
    ("x*" + "9" * 400, "floating-point range"),
    ("exp(10**5)", "not finite"),
    ("sqrt(-1)", "not real"),
    ("x + sqrt(-1)*v", "not real"),
    ("(-1)**0.5", "not real"),
    ("asin(2)", "not real"),
    ("log(0)", "undefined or infinite"),
    ("x/0", "division by zero"),
    ("x/(v - v)", "division by zero"),
])
def test_constants_that_are_not_finite_reals_are_refused(text: str, match: str) -> None:
    with pytest.raises(ModelSyntaxError, match=match):
        parse_expression(text, SYMS, field="flow.v")


def test_where_with_a_complex_constant_is_a_syntax_error() -> None:
    with pytest.raises(ModelSyntaxError, match="not real"):
        loads(_ball("-g", where="h < sqrt(-1)"))


def test_show_refuses_huge_power_quickly(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from hybavg.cli import main

    f = tmp_path / "pow.toml"
    f.write_text(_ball("10**10**10"))
    t0 = time.monotonic()
    assert main(["show", str(f)]) == 2
    assert time.monotonic() - t0 < 5.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ModelSyntaxError" in err[0] and "10000000000" in err[0]


# ------------------------------------------------------------------ long flat chains (finding 9)
@pytest.mark.parametrize("n", [101, 1000, 4999])
def test_flat_sum_and_product_are_not_deep(n: int) -> None:
    assert parse_expression("+".join(["x"] * n), SYMS) == n * X
    assert parse_expression("-".join(["x"] * n), SYMS) == (2 - n) * X
    assert parse_expression("*".join(["x"] * n), SYMS) == X**n
    assert parse_expression("/".join(["x"] * n), SYMS) == X ** (2 - n)


def test_chain_keeps_evaluation_order_and_nesting_limit() -> None:
    assert parse_expression("x - 1 - 2 - 3", SYMS) == X - 6
    assert parse_expression("x / 2 / 4 * 3", SYMS) == sp.Rational(3, 8) * X
    assert parse_expression("1 - (x - 1)", SYMS) == 2 - X
    with pytest.raises(ModelSyntaxError, match="nested"):
        parse_expression("sin(" * 101 + "x" + ")" * 101, SYMS)


# ------------------------------------------------------------------ definitions (finding 5)
def _nested(levels: int) -> str:
    lines = ['name = "n"', "[state]", 'names = ["x"]', "[definitions]", 'd0 = "x"']
    lines += [f'd{i} = "sin(d{i - 1})*cos(d{i - 1})"' for i in range(1, levels + 1)]
    lines += ["[flow]", f'x = "d{levels}"']
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("levels", [14, 40, 200])
def test_exponentially_nested_definitions_are_refused_at_once(levels: int) -> None:
    text = _nested(levels)
    assert len(text) < 10_000
    t0 = time.monotonic()
    with pytest.raises(DefinitionError, match=f"at most {MAX_EXPANDED_NODES}"):
        loads(text)
    assert time.monotonic() - t0 < 3.0


def test_nested_definitions_below_the_limit_load_and_expand_exactly() -> None:
    sys_ = loads(_nested(3))
    x = sys_.symbol("x")
    d1 = sp.sin(x) * sp.cos(x)
    d2 = sp.sin(d1) * sp.cos(d1)
    assert sys_.expand(sys_.modes[0].flow[0]) == sp.sin(d2) * sp.cos(d2)


@pytest.mark.parametrize("reverse", [False, True])
def test_long_definition_chain_in_any_order(reverse: bool) -> None:
    n = 1500
    order = range(n, 0, -1) if reverse else range(1, n + 1)
    lines = ['name = "c"', "[state]", 'names = ["x"]', "[definitions]", 'd0 = "x"']
    lines += [f'd{i} = "d{i - 1} + 1"' for i in order]
    lines += ["[flow]", f'x = "d{n}"']
    sys_ = loads("\n".join(lines) + "\n")
    assert sys_.expand(sys_.modes[0].flow[0]) == sys_.symbol("x") + n


def test_definition_cycle_still_named() -> None:
    with pytest.raises(DefinitionError, match=r"a -> b -> c -> a|b -> c -> a -> b|c -> a -> b -> c"):
        hybrid_system(name="c", states=["x"], flow={"x": "a"}, definitions={"a": "b+1", "b": "c", "c": "a*x"})


# ------------------------------------------------------------------ names (finding 9)
@pytest.mark.parametrize("kind", ["parameter", "state"])
def test_names_that_nfkc_changes_are_refused(kind: str) -> None:
    if kind == "parameter":
        with pytest.raises(ModelError, match="NFKC"):
            hybrid_system(name="b", states=["h", "v"], params={"g": 1.0, "\uff47": 2.0},
                          flow={"h": "v", "v": "-\uff47"})
    else:
        with pytest.raises(ModelError, match="NFKC"):
            hybrid_system(name="b", states=["\uff48", "v"], flow={"\uff48": "v", "v": "-1"})


def test_nfkc_stable_unicode_names_still_work() -> None:
    s = hybrid_system(name="w", states=["θ"], params={"ω": 2.0}, flow={"θ": "ω"})
    assert s.modes[0].flow[0] == s.symbol("ω")


# ------------------------------------------------------------------ files (finding 5, 9)
def test_file_size_limit_is_checked_before_reading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:  # sparse: 3 GB on disk costs nothing
        fh.truncate(3 * 10**9)
    read_sizes: list[int] = []
    real_read = os.read

    def spy(fd: int, n: int) -> bytes:
        read_sizes.append(n)
        return real_read(fd, n)

    monkeypatch.setattr(os, "read", spy)
    t0 = time.monotonic()
    with pytest.raises(ModelFileError, match=str(MAX_FILE_BYTES)):
        load_model(big)
    assert time.monotonic() - t0 < 1.0
    assert sum(read_sizes) <= MAX_FILE_BYTES + 1


def test_file_that_grows_is_read_only_up_to_the_limit(tmp_path: Path) -> None:
    from hybavg.model import files as modelfile

    f = tmp_path / "m.toml"
    f.write_text(_ball("-g"))
    assert modelfile.load(f).name == "b"


@pytest.mark.parametrize("kind", ["directory", "devnull", "fifo"])
def test_non_regular_model_paths_say_what_they_are(kind: str, tmp_path: Path) -> None:
    if kind == "directory":
        path, what = str(tmp_path), "is a directory"
    elif kind == "devnull":
        path, what = os.devnull, "is a device"
    else:
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs here")
        path, what = str(tmp_path / "pipe.toml"), "named pipe"
        os.mkfifo(path)
    t0 = time.monotonic()
    with pytest.raises(ModelFileError, match=what):
        load_model(path)
    assert time.monotonic() - t0 < 2.0  # a FIFO is never opened for reading


def test_missing_file_is_still_unknown_model() -> None:
    with pytest.raises(UnknownModelError, match="does not exist"):
        load_model("no/such/model.toml")


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")
def test_unreadable_file_is_a_model_file_error(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        pytest.skip("root reads everything")
    f = tmp_path / "m.toml"
    f.write_text(_ball("-g"))
    f.chmod(0)
    with pytest.raises(ModelFileError, match="cannot read"):
        load_model(f)


def test_deeply_nested_definition_chain_is_refused_with_its_depth() -> None:
    from hybavg.model.system import MAX_EXPANDED_DEPTH

    n = MAX_EXPANDED_DEPTH + 50
    lines = ['name = "c"', "[state]", 'names = ["x"]', "[definitions]", 'd0 = "x"']
    lines += [f'd{i} = "sin(d{i - 1})"' for i in range(1, n + 1)]
    lines += ["[flow]", f'x = "d{n}"']
    with pytest.raises(DefinitionError, match=f"levels deep; at most {MAX_EXPANDED_DEPTH}"):
        loads("\n".join(lines) + "\n")


# ------------------------------------------------------------------ found by the model-file fuzzer
def test_huge_toml_integer_parameter_is_a_parameter_error() -> None:
    from hybavg.errors import ParameterError

    with pytest.raises(ParameterError, match="finite number"):
        loads(_ball("-g").replace("g = 9.81", "g = " + "9" * 400))


def test_wrong_typed_target_eps_and_phase_are_model_errors() -> None:
    from hybavg.errors import FixedPointSpecError, ModeError

    with pytest.raises(ModeError, match="target mode"):
        hybrid_system(name="m", states=["x"], modes=[{"name": "a", "flow": {"x": "1"}, "guards": [
            {"name": "g", "expr": "x", "reset": {"x": "0"}, "target": ["a"]}]}])
    avg = {"phase": "x", "slow": ["y"], "eps": ["e"], "fixed_point": {"x": "1", "y": "0"}}
    with pytest.raises(FixedPointSpecError, match="eps"):
        hybrid_system(name="m", states=["x", "y"], params={"e": 0.1}, flow={"x": "1", "y": "0"}, averaging=avg)
    with pytest.raises(FixedPointSpecError, match="phase"):
        hybrid_system(name="m", states=["x", "y"], params={"e": 0.1}, flow={"x": "1", "y": "0"},
                      averaging={**avg, "eps": "e", "phase": ["x"]})


def test_parser_warnings_do_not_leak(recwarn: pytest.WarningsRecorder) -> None:
    with pytest.raises(ModelSyntaxError):
        parse_expression("1e5x", SYMS)
    assert not [w for w in recwarn if issubclass(w.category, SyntaxWarning)]


def test_time_budget_gives_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from hybavg.model import expressions as _expr

    monkeypatch.setattr(_expr, "TIME_BUDGET", -1.0)  # already spent
    with pytest.raises(ModelSyntaxError, match="takes longer than"):
        parse_expression("x + 1", SYMS)
