"""Small models for the event tests: a sliding surface, a surface both flows cross, balls with
guards that have multiple roots (model files are data: built as TOML text)."""

from __future__ import annotations

import hybavg
from hybavg.model.files import loads


def two_sided(rate_above: str, rate_below: str, reset: str = "x") -> hybavg.HybridSystem:
    """States x, y (y' = 1, a clock); mode `above` has x' = rate_above and guard `down` (x falling ->
    `below`), mode `below` has x' = rate_below and guard `up` (x rising -> `above`); both resets
    x -> `reset`, y -> y. With rates -c and +c both flows point into x = 0: a sliding surface."""
    return loads(f"""
name = "two-sided"
[state]
names = ["x", "y"]
[parameters]
c = 1.0
[[modes]]
name = "above"
[modes.flow]
x = "{rate_above}"
y = "1"
[[modes.guards]]
name = "down"
expr = "x"
direction = "falling"
to = "below"
[modes.guards.reset]
x = "{reset}"
y = "y"
[[modes]]
name = "below"
[modes.flow]
x = "{rate_below}"
y = "1"
[[modes.guards]]
name = "up"
expr = "x"
direction = "rising"
to = "above"
[modes.guards.reset]
x = "{reset}"
y = "y"
""", source="<two-sided>")


def ball(expr: str, reset_h: str = "0") -> hybavg.HybridSystem:
    """Free fall h'' = -g with the impact guard ``expr`` (falling) and reset (h, v) -> (reset_h, -e v)."""
    return loads(f"""
name = "ball-guard"
[state]
names = ["h", "v"]
[parameters]
g = 9.81
e = 1.0
[flow]
h = "v"
v = "-g"
[[guards]]
name = "impact"
expr = "{expr}"
direction = "falling"
[guards.reset]
h = "{reset_h}"
v = "-e*v"
""", source="<ball-guard>")


# x' = 1 is integrated exactly: without the caps every step would be ten times the last
#: the built-in hopper's text with its guard's region widened to psi > 0.5, which holds tan's pole at
#: pi/2 (tan > 0 on (0.5, pi/2): no other root there), so that the engine searches tan as written and
#: tells its pole from its roots (the built-in's region lets it search the pole-free multiple)
POLE_INSIDE = ('where = ["psi > pi/2"', 'where = ["psi > 0.5"')


def line_guard(expr: str, direction: str = "either", where: tuple[str, ...] = ()) -> hybavg.HybridSystem:
    """States x, y with x' = 1, y' = 0 and one guard ``expr`` (parameter s = 1), identity reset;
    optionally a direction and a region (``where``, strict inequalities)."""
    region = ", ".join(f'"{w}"' for w in where)
    return loads(f"""
name = "line-guard"
[state]
names = ["x", "y"]
[parameters]
s = 1.0
[flow]
x = "1"
y = "0"
[[guards]]
name = "g"
expr = "{expr}"
direction = "{direction}"
where = [{region}]
[guards.reset]
x = "x"
y = "y"
""", source="<line-guard>")
