"""``hybavg sweep``: the CSV table, the map, JSON, the progress bar only on a terminal, and errors as one
line on stderr with exit code 2. Hopper closed forms as in test_sweep.py."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hybavg
from hybavg.cli import main
from hybavg.cli.sweep import parse_grid
from hybavg.errors import ParameterError

OMEGA, G, EPS = 50.0, 9.81, 2.0


def test_parse_grid() -> None:
    axes = parse_grid(["k=0.2:0.8:4", "beta=5,10,20"])
    np.testing.assert_array_equal(axes["k"], np.linspace(0.2, 0.8, 4))
    np.testing.assert_array_equal(axes["beta"], [5.0, 10.0, 20.0])
    assert list(axes) == ["k", "beta"]


@pytest.mark.parametrize(("item", "match"), [
    ("k", "expected NAME"),
    ("k=1:2", "START:STOP:N"),
    ("k=1:2:0", "at least 1"),
    ("k=1:2:2.5", "N an integer"),
    ("k=a,b", "numbers"),
    ("k=1:inf:3", "finite"),
])
def test_parse_grid_refuses(item: str, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        parse_grid([item])


def test_csv_plot_and_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "t.csv", tmp_path / "m.png"
    assert main(["sweep", "hopper", "--grid", "k=0.2:0.8:4", "--grid", "beta=5:20:3", "--out", str(out),
                 "--plot", str(png), "--quiet"]) == 0
    text, err = capsys.readouterr()
    assert err == ""  # no progress bar when stderr is not a terminal
    assert "12 points" in text and "OK 12" in text and "stable 12" in text
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 12
    for r in rows:
        k, beta = float(r["k"]), float(r["beta"])
        dr = 1 - EPS * G * beta**2 / (k * OMEGA**3)
        assert r["status"] == "OK"
        assert float(r["fixed_point.a"]) == pytest.approx(k / beta, rel=1e-12)
        assert abs(float(r["spectral_radius"]) - abs(dr * math.exp(-math.pi * EPS * beta / (2 * OMEGA)))) < 1e-8
        assert abs(float(r["predicted_spectral_radius"]) - abs(dr * (1 - math.pi * EPS * beta / (2 * OMEGA)))) < 1e-10
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_json_equals_the_library(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "hopper", "--grid", "k=0.3,0.6", "-p", "eps=0.5", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    res = hybavg.sweep("hopper", {"k": [0.3, 0.6]}, params={"eps": 0.5}, progress=False)
    assert d["shape"] == [2] and d["axes"] == {"k": [0.3, 0.6]}
    assert d["columns"]["spectral_radius"] == res.spectral_radius.tolist()
    assert d["columns"]["eps"] == [0.5, 0.5]
    assert d["columns"]["verdict"] == ["stable", "stable"]


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="needs a POSIX pseudo-terminal")
def test_progress_bar_only_on_a_terminal(tmp_path: Path) -> None:
    # stderr a pipe: nothing on it; a pseudo-terminal: tqdm draws there (unless --quiet)
    import fcntl
    import pty
    import struct
    import termios

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(hybavg.__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    argv = [sys.executable, "-m", "hybavg", "sweep", "hopper", "--grid", "k=0.3:0.5:3"]
    piped = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
    assert piped.returncode == 0 and piped.stderr == ""
    for extra, want in (([], True), (["--quiet"], False)):
        master, slave = pty.openpty()
        # a terminal 120 columns wide (a fresh pty is 0 x 0, and tqdm draws nothing in zero columns)
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
        proc = subprocess.Popen(argv + extra, stdout=subprocess.PIPE, stderr=slave, env=env)
        os.close(slave)
        chunks = []
        try:
            while True:  # read while the child runs: the terminal's buffer is small
                try:
                    b = os.read(master, 4096)
                except OSError:  # EIO: the child closed its end
                    break
                if not b:
                    break
                chunks.append(b)
            stdout = proc.communicate(timeout=600)[0]
        finally:
            os.close(master)
        assert proc.returncode == 0 and b"3 points" in stdout
        assert (b"sweep vertical-hopper" in b"".join(chunks)) is want


@pytest.mark.parametrize(("argv", "text"), [
    (["hopper", "--grid", "kk=1:2:2"], "not a parameter"),
    (["hopper", "--grid", "k=1:2"], "START:STOP:N"),
    (["hopper", "--grid", "k=0.4,0.5", "--plot", "x.png"], "two --grid axes"),
    (["hopper", "--grid", "k=0.4", "-p", "k=0.5"], "also a --grid axis"),
    (["hopper", "--grid", "k=0.4", "--workers", "0"], "--workers"),
    (["hopper", "--grid", "k=0.4", "--guess", "b=1"], "not section coordinates"),
])
def test_errors_are_one_line_on_stderr(capsys: pytest.CaptureFixture[str], argv: list[str], text: str) -> None:
    assert main(["sweep", *argv, "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and text in err and err.startswith("hybavg: error: ")
