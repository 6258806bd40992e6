"""The model's own DOP853 stages (`stages_d8`: one model call per step attempt, the stage states in
locals) give the bits of the engine's stages (`_stages_d8` calling `flow` eleven times).

The same segments, from the same states, with the model's descriptor and with a copy whose
``stages_d8`` slot is 0: every status, count, time, state and stored sample must agree to the last
bit, for every test model and built-in, every mode, with and without samples; and the generated
function's stage weights are the tableau's nonzero weights in the engine's order.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from hybavg import load_model
from hybavg._codegen import compile_model, generate_source
from hybavg._engine import kernels as K
from hybavg._engine.contract import MD_FLOW_GUARD_VG, MD_STAGES_D8, METHOD_DOP853, W_YNEW
from hybavg._engine.tableaus import _D8_A

from .._paths import SRC
from .test_codegen import MODELS
from .test_fused_guard import BUILTINS, _run

RNG = np.random.default_rng(20261225)


@pytest.mark.parametrize("name", sorted(MODELS) + [*BUILTINS, "hopper"])
@pytest.mark.parametrize("fused", [True, False])
def test_model_stages_are_bit_identical(name: str, fused: bool) -> None:
    if name in MODELS:
        system, lo, hi = MODELS[name]()
    else:
        system, lo, hi = load_model(name), np.full(2, -1.0), np.full(2, 1.0)
        if name == "hopper":
            lo, hi = np.array([0.0, 0.02]), np.array([3.0, 0.08])
    c = compile_model(system)
    md = K.bind(c.md).copy()
    assert md[MD_STAGES_D8] != 0
    if not fused:  # the stages with and without the fused step end
        md[MD_FLOW_GUARD_VG] = 0
    plain = md.copy()
    plain[MD_STAGES_D8] = 0
    steps = 0
    for x0 in lo + (hi - lo) * RNG.random((8, len(lo))):
        for mode in range(len(c.mode_names)):
            for cap in (0, 400):
                own = _run(md, c, mode, x0, METHOD_DOP853, cap)
                assert own == _run(plain, c, mode, x0, METHOD_DOP853, cap), (name, x0, mode, cap)
                steps += np.array(own[1][1:2]).view(np.float64)[0]
    assert steps > 0


def test_stage_weights_are_the_engines() -> None:
    """Each stage state of the generated text sums the tableau's nonzero weights of its row, in the
    order of the engine's `_stages_d8` (whose own order is checked against the tableau here too)."""
    text = generate_source(load_model("vanderpol"))
    body = text[text.index("def stages_d8"):]
    engine = (SRC / "hybavg" / "_engine" / "kernels.py").read_text(encoding="utf-8")
    engine = engine[engine.index("def _stages_d8"):engine.index("def _extra_stages_d8")]
    for j in range(1, 13):
        nz = [i for i in range(j) if _D8_A[j, i] != 0.0]
        assert [int(i) for jj, i in re.findall(r"A\[(\d+), (\d+)\]", engine) if int(jj) == j] == nz
        target = f"w[{W_YNEW} * s + 0] = " if j == 12 else "x_0 = "
        lines = [ln.strip() for ln in body.splitlines() if ln.strip().startswith(target)]
        line = lines[0] if j == 12 else lines[j - 1]
        assert re.findall(r"k(\d+)_0", line) == [str(i) for i in nz]
        assert [float(v) for v in re.findall(r"(-?[0-9.e+-]+) \* k\d+_0", line)] == [_D8_A[j, i] for i in nz]
