"""Equation citations use the paper's printed numbers, with the LaTeX label in parentheses: "eq. (4) (npDRgeneral)".

The table below is the paper's numbered equations in order of appearance (IEEEtran numbers every
``align``/``equation`` row without ``\\nonumber``, in one sequence through the appendix; ``align*`` and
``\\[ \\]`` are not numbered). ``None`` is a numbered equation without a ``\\label`` (the hopper's equations of
motion, the integral after (vertHopAvgFP), Sec. IV's W, the counterexample's linearisation, the appendix's
augmented field). Rows that share an ``align`` are numbered one by one: (origCC) is (14), (avgCC) (15).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from .._paths import ROOT

PAPER_ORDER = (
    "TTI", "vftRst", "gradTTI", "npDRgeneral", "OriginalSystem", "AveragedSystem", "DRtaylor", "constG", "fftRst",
    "equiv", "ddphase", "Kjordan", "Eeps", "origCC", "avgCC", "Qdefs", "Pdefs", "flowJacTI", "retMapJac1",
    "DROeps2", "retMapJacUnAvg", None, "vhEPcoords", "vhControlStance", "vertHopVF", "vertHopAvgFP", None,
    "vertHopAvgVF", "vertHopGuard", "vertHopReset", "vhWeaklyVarying", "vhResetFFT", None, None, None,
    "LTVForJac", "AofLTV", "peanoBaker", "flowJacToOeps",
)
NUMBER = {label: i + 1 for i, label in enumerate(PAPER_ORDER) if label is not None}
LABELS = "|".join(sorted(NUMBER, key=len, reverse=True))

#: Files whose citations are not yet in the numbered form (none).
NOT_YET: tuple[str, ...] = ()


def _files() -> list[Path]:
    out = []
    for sub, pattern in (("src", "**/*.py"), ("src", "**/*.toml"), ("docs", "*.md"), ("examples", "*"),
                         ("tests", "**/*.py")):
        out += [p for p in (ROOT / sub).glob(pattern) if p.is_file()]
    out += [ROOT / "README.md"]
    return [p for p in out if p.exists() and p.suffix in (".py", ".toml", ".md")]


NUMBERED = re.compile(rf"\((\d+)\) \(({LABELS})\)")
BARE = re.compile(rf"\b[Ee]qs?\.\s*(\(({LABELS})\)|({LABELS})\b)")


def test_table_numbers() -> None:
    # spot checks of the table itself, counted by hand in the LaTeX source
    assert (NUMBER["TTI"], NUMBER["npDRgeneral"], NUMBER["AveragedSystem"], NUMBER["DRtaylor"]) == (1, 4, 6, 7)
    assert (NUMBER["retMapJac1"], NUMBER["vertHopVF"], NUMBER["vhResetFFT"]) == (19, 25, 32)
    assert len(PAPER_ORDER) == 39 and len(NUMBER) == 34


def test_every_cited_number_matches_its_label() -> None:
    wrong, seen = [], 0
    for path in _files():
        for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if path.name == Path(__file__).name:
                continue
            for m in NUMBERED.finditer(line):
                seen += 1
                if int(m.group(1)) != NUMBER[m.group(2)]:
                    wrong.append(f"{path.relative_to(ROOT)}:{k}: ({m.group(1)}) ({m.group(2)}), "
                                 f"printed number {NUMBER[m.group(2)]}")
    assert not wrong, "\n".join(wrong)
    assert seen >= 40          # the citations exist (not a scan of nothing)


def test_no_citation_by_label_alone() -> None:
    bare = []
    for path in _files():
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(NOT_YET) or path.name == Path(__file__).name:
            continue
        for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            bare += [f"{rel}:{k}: {m.group(0)}" for m in BARE.finditer(line)]
    assert not bare, "\n".join(bare)


@pytest.fixture(scope="module")
def hopper_texts() -> list[str]:
    import hybavg

    rep = hybavg.analyze("hopper")
    return [str(rep), rep._repr_markdown_(), rep._repr_html_()]


def test_analysis_text_cites_by_number(hopper_texts: list[str]) -> None:
    text = hopper_texts[0]
    assert "(eq. (4) (npDRgeneral))" in text and "eps-series of eq. (4) (npDRgeneral)" in text
    for t in hopper_texts:
        assert not BARE.search(t), BARE.search(t)
        for m in NUMBERED.finditer(t):
            assert int(m.group(1)) == NUMBER[m.group(2)]
