"""The symbolic hybrid system: states, modes, flows, guards, resets, parameters, averaging data.

A :class:`HybridSystem` is immutable and validated when it is built. Expressions are SymPy objects
over real symbols (one per state, parameter and definition); helper definitions stay as symbols in
the stored expressions (for readable display) and are substituted by :meth:`HybridSystem.expand`.

Notation (paper, Def. 1): x = (x1, x2) with x1 the phase and x2 the slow states; the flow is
F(x) = omega e1 + eps [F1; F2] (a constant nominal phase rate omega is accepted, docs/paper-notes.md#2); the
guard is G = gamma^{-1}(0); the reset is R; x* = (x1*, x2*) is the averaging fixed point.
"""

from __future__ import annotations

import dataclasses
import hashlib
import keyword
import math
import numbers
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, TypeAlias

import sympy as sp

from ..errors import (
    ComponentError,
    DefinitionError,
    DirectionError,
    FixedPointSpecError,
    FlowComponentError,
    ModeError,
    ModelError,
    ParameterError,
    ResetComponentError,
    UnknownSymbolError,
)
from .expressions import RESERVED, parse_expression

Direction = Literal["rising", "falling", "either"]
DIRECTIONS: dict[str, int] = {"rising": 1, "falling": -1, "either": 0}
DEFAULT_MODE = "main"

ExprLike: TypeAlias = "str | float | int | sp.Basic"


@dataclass(frozen=True)
class Guard:
    """A guard surface gamma(x) = 0 with its reset.

    Parameters
    ----------
    name : str
        Name of the guard (unique within the system).
    expr : str or SymPy expression
        gamma(x); the event is a zero crossing of gamma in ``direction``.
    direction : {'rising', 'falling', 'either'}
        Which crossings count: gamma going from negative to positive, the reverse, or both.
    reset : mapping state -> expression
        R(x), one expression per state (use the state's own name for "unchanged").
    where : sequence of str or SymPy strict inequalities
        The guard is active only where all of them hold (e.g. to pick one branch of tan).
    target : str, optional
        Mode entered after the reset; default: the mode the guard belongs to.
    """

    name: str
    expr: Any
    direction: str = "either"
    reset: Any = None
    where: Any = ()
    target: str | None = None

    @property
    def direction_sign(self) -> int:
        """+1 for rising, -1 for falling, 0 for either."""
        return DIRECTIONS[self.direction]


def where_margin(rel: sp.Basic) -> sp.Basic:
    """The margin of a ``where`` inequality: ``lhs - rhs`` for ``lhs > rhs``, ``rhs - lhs`` for
    ``lhs < rhs``, so that the guard's region is where every margin is positive (the builder
    accepts strict inequalities only)."""
    if isinstance(rel, sp.StrictGreaterThan | sp.GreaterThan):
        return rel.lhs - rel.rhs
    return rel.rhs - rel.lhs


@dataclass(frozen=True)
class Mode:
    """One mode (domain) of a hybrid system: a flow and the guards that leave it.

    Parameters
    ----------
    name : str
        The mode's name (unique within the system).
    flow : mapping state name -> expression
        The vector field in this mode, one expression (text or SymPy) per state; stored by
        :class:`HybridSystem` as a tuple in state order.
    guards : sequence of Guard
        The guards that can fire in this mode (each with its reset and target mode).
    """

    name: str
    flow: Any
    guards: tuple[Guard, ...] = ()


@dataclass(frozen=True)
class Averaging:
    """Averaging data of Def. 1: phase x1, slow states x2, the eps parameter, the fixed point x*.

    Parameters
    ----------
    phase : str
        The state that is the phase coordinate x1.
    slow : tuple of str
        The slow states x2, in the order of the section coordinates.
    eps : str
        The parameter that is the small parameter eps of Def. 1.
    fixed_point : mapping state name -> SymPy expression
        x* = (x1*, x2*) of Def. 1 (iii)/(v), over the parameters: x1* the phase period, x2* the
        fixed point of the averaged system.
    """

    phase: str
    slow: tuple[str, ...]
    eps: str
    fixed_point: Mapping[str, sp.Basic]

    def fixed_point_exprs(self) -> tuple[sp.Basic, ...]:
        """x* as (x1*, x2*_1, ..., x2*_n) expressions over the parameters."""
        return tuple(self.fixed_point[name] for name in (self.phase, *self.slow))


@dataclass(frozen=True, eq=False)
class HybridSystem:
    """An immutable, validated symbolic hybrid system. Build it with :func:`hybrid_system`.

    Attributes
    ----------
    name, description : str
    states : tuple of str
        State names; x[i] is ``states[i]``.
    modes : tuple of Mode
        Each flow is a tuple of SymPy expressions in state order; each guard's ``expr`` is a SymPy
        expression, ``reset`` a tuple in state order, ``where`` a tuple of strict inequalities and
        ``target`` a mode name.
    params : mapping str -> float
        Parameter names and values (declaration order is the order of the compiled parameter array).
    definitions : mapping str -> SymPy expression
        Helper definitions (may use states, parameters and other definitions).
    averaging : Averaging or None
    source : str or None
        File the system was read from, if any.
    """

    name: str
    states: tuple[str, ...]
    modes: tuple[Mode, ...]
    params: Mapping[str, float]
    definitions: Mapping[str, sp.Basic] = field(default_factory=lambda: MappingProxyType({}))
    averaging: Averaging | None = None
    description: str = ""
    source: str | None = None
    _symbols: Mapping[str, sp.Symbol] = field(default_factory=lambda: MappingProxyType({}), repr=False)

    # ------------------------------------------------------------------ symbols and expressions
    def symbol(self, name: str) -> sp.Symbol:
        """The SymPy symbol of a state, parameter or definition."""
        try:
            return self._symbols[name]
        except KeyError:
            raise UnknownSymbolError(f"{name!r} is not a state, parameter or definition of "
                                     f"{self.name!r}") from None

    @property
    def state_symbols(self) -> tuple[sp.Symbol, ...]:
        """Symbols of the states, in state order."""
        return tuple(self._symbols[s] for s in self.states)

    @property
    def param_symbols(self) -> tuple[sp.Symbol, ...]:
        """Symbols of the parameters, in declaration order."""
        return tuple(self._symbols[p] for p in self.params)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Parameter names, in declaration order."""
        return tuple(self.params)

    def expand(self, expr: sp.Basic) -> sp.Basic:
        """Substitute every helper definition (recursively) into ``expr``."""
        if not self.definitions:
            return expr
        return expr.xreplace(self._expanded_definitions())

    def param_subs(self, *, eps_zero: bool = False, exclude: Sequence[str] = ()) -> dict[sp.Symbol, sp.Basic]:
        """The substitution {parameter symbol: its value} (17-digit floats, so that a value
        survives SymPy's arithmetic to the last bit), with the averaging data's eps set to 0 when
        ``eps_zero``, and without the parameters named in ``exclude``."""
        subs: dict[sp.Symbol, sp.Basic] = {self.symbol(k): sp.Float(v, 17) for k, v in self.params.items()
                                           if k not in exclude}
        if eps_zero:
            if self.averaging is None:
                raise ModelError(f"model {self.name!r} has no averaging data, hence no eps to set to 0")
            subs[self.symbol(self.averaging.eps)] = sp.Integer(0)
        return subs

    def fixed_point_expr(self, state: str) -> sp.Basic:
        """The averaging data's x* component of ``state``, over the parameters, definitions expanded."""
        if self.averaging is None:
            raise ModelError(f"model {self.name!r} has no averaging data, hence no fixed point x*")
        return self.expand(self.averaging.fixed_point[state])

    def fixed_point_value(self, state: str, *, eps_zero: bool = False) -> float:
        """The averaging data's x* component of ``state`` at the system's parameter values (at
        eps = 0 when ``eps_zero``), evaluated with 17 digits."""
        return float(sp.N(self.fixed_point_expr(state).xreplace(self.param_subs(eps_zero=eps_zero)), 17))

    def _expanded_definitions(self) -> dict[sp.Symbol, sp.Basic]:
        cache = self.__dict__.get("_expanded_cache")
        if cache is None:
            cache = _expand_definitions(self.definitions, self._symbols)
            object.__setattr__(self, "_expanded_cache", cache)
        return cache

    def mode(self, name: str) -> Mode:
        """The mode called ``name``."""
        for m in self.modes:
            if m.name == name:
                return m
        raise ModeError(f"no mode {name!r} in {self.name!r} (modes: {', '.join(self.mode_names)})")

    @property
    def mode_names(self) -> tuple[str, ...]:
        """Names of the modes, in order."""
        return tuple(m.name for m in self.modes)

    @property
    def guards(self) -> tuple[Guard, ...]:
        """All guards over all modes, in the global order used by the compiled code."""
        return tuple(g for m in self.modes for g in m.guards)

    @property
    def guard_mode_indices(self) -> tuple[int, ...]:
        """The index of each guard's mode, in the guards' global order."""
        return tuple(i for i, m in enumerate(self.modes) for _ in m.guards)

    def guard(self, name: str) -> Guard:
        """The guard called ``name``."""
        for g in self.guards:
            if g.name == name:
                return g
        raise ModelError(f"no guard {name!r} in {self.name!r} "
                         f"(guards: {', '.join(g.name for g in self.guards)})")

    def guard_mode(self, name: str) -> Mode:
        """The mode a guard belongs to."""
        for m in self.modes:
            if any(g.name == name for g in m.guards):
                return m
        raise ModelError(f"no guard {name!r} in {self.name!r}")

    def flow_matrix(self, mode: str | None = None, *, expand: bool = True) -> sp.Matrix:
        """F as a column matrix (definitions substituted unless ``expand=False``)."""
        m = self.modes[0] if mode is None else self.mode(mode)
        exprs = [self.expand(e) if expand else e for e in m.flow]
        return sp.Matrix(exprs)

    # ------------------------------------------------------------------ values
    def with_params(self, **values: float) -> HybridSystem:
        """A new system with some parameter values replaced; everything else is unchanged."""
        new = dict(self.params)
        for key, value in values.items():
            if key not in self.params:
                raise ParameterError(f"unknown parameter {key!r} for {self.name!r} "
                                     f"(parameters: {', '.join(self.params) or 'none'})")
            new[key] = _check_param_value(key, value)
        return dataclasses.replace(self, params=MappingProxyType(new))

    # ------------------------------------------------------------------ identity
    def structure_key(self) -> str:
        """Hash of everything except parameter values and descriptions (the compiled code's key)."""
        parts = [repr(self.states), repr(tuple(self.params))]
        for m in self.modes:
            parts.append(f"mode {m.name}")
            parts.extend(sp.srepr(self.expand(e)) for e in m.flow)
            for g in m.guards:
                parts.append(f"guard {g.name} {g.direction} {g.target}")
                parts.append(sp.srepr(self.expand(g.expr)))
                parts.extend(sp.srepr(self.expand(w)) for w in g.where)
                parts.extend(sp.srepr(self.expand(r)) for r in g.reset)
        if self.averaging is not None:
            parts.append(f"phase {self.averaging.phase}")
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()

    def __repr__(self) -> str:
        return (f"HybridSystem(name={self.name!r}, states={self.states!r}, modes={self.mode_names!r}, "
                f"params={dict(self.params)!r})")


# ====================================================================== construction
#: Largest size (nodes of the expression tree, definitions substituted) of one expression. Nested
#: definitions can describe trees exponentially larger than their text (d_i = sin(d_{i-1})*cos(d_{i-1})),
#: which code generation would have to differentiate and print; such models are refused at once. The
#: shipped models stay below 40 nodes.
MAX_EXPANDED_NODES = 10_000
#: Largest nesting depth (of functions and powers; sums and products are flat) of one expression with
#: its definitions substituted: SymPy recurses on it.
MAX_EXPANDED_DEPTH = 250


def _check_name(kind: str, name: object) -> str:
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise ModelError(f"{kind} name {name!r} is not a valid identifier")
    # Python's parser reads identifiers in NFKC form (fullwidth 'ｇ' is read as 'g'), so a name that
    # NFKC changes could never be referenced, or would silently alias another name.
    normal = unicodedata.normalize("NFKC", name)
    if normal != name:
        raise ModelError(f"{kind} name {name!r} is not in Unicode NFKC form (expressions read it as "
                         f"{normal!r}); write {normal!r}")
    if name.startswith("__"):
        raise ModelError(f"{kind} name {name!r} may not start with '__'")
    if name in RESERVED:
        raise ModelError(f"{kind} name {name!r} is reserved (a function or constant)")
    return name


def _check_param_value(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"parameter {name!r} must be a real number, got {type(value).__name__} "
                             f"{value!r}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float range (TOML integers are unbounded)
        v = math.inf
    if not math.isfinite(v):
        text = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:20]}... ({len(repr(value))} digits)"
        raise ParameterError(f"parameter {name!r} must be a finite number (|value| < 1.8e308), got {text}")
    return v


def _definition_order(definitions: Mapping[str, sp.Basic]) -> list[str]:
    """Definitions in dependency order (each after those it uses); raises DefinitionError on a cycle.
    Iterative, so a long chain of definitions does not exhaust the Python stack."""
    uses = {name: sorted(s.name for s in expr.free_symbols if s.name in definitions)
            for name, expr in definitions.items()}
    order: list[str] = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in definitions:
        if state.get(root) == 2:
            continue
        path: list[str] = [root]
        todo: list[list[str]] = [list(uses[root])]
        state[root] = 1
        while path:
            if todo[-1]:
                nxt = todo[-1].pop()
                st = state.get(nxt)
                if st == 2:
                    continue
                if st == 1:
                    cycle = " -> ".join([*path[path.index(nxt):], nxt])
                    raise DefinitionError(f"definition {nxt!r} refers to itself ({cycle})")
                state[nxt] = 1
                path.append(nxt)
                todo.append(list(uses[nxt]))
            else:
                done = path.pop()
                todo.pop()
                state[done] = 2
                order.append(done)
    return order


def _expand_definitions(definitions: Mapping[str, sp.Basic],
                        symbols: Mapping[str, sp.Symbol]) -> dict[sp.Symbol, sp.Basic]:
    """Definitions with every other definition substituted; raises on cycles. The substituted
    expressions share the objects of the definitions they use (a DAG), so this is linear in the
    size of the definitions' text."""
    done: dict[str, sp.Basic] = {}
    for name in _definition_order(definitions):
        expr = definitions[name]
        subs = {s: done[s.name] for s in expr.free_symbols if s.name in definitions}
        done[name] = expr.xreplace(subs) if subs else expr
    return {symbols[name]: done[name] for name in definitions}


def _expanded_size(expr: sp.Basic, def_sizes: Mapping[sp.Basic, tuple[int, int]],
                   memo: dict[sp.Basic, tuple[int, int]]) -> tuple[int, int]:
    """(nodes, depth) of ``expr`` as a tree once every definition symbol (whose (nodes, depth) are
    ``def_sizes``) is substituted; linear in the size of the DAG: nothing is expanded."""
    stack: list[tuple[sp.Basic, bool]] = [(expr, False)]
    while stack:
        node, ready = stack.pop()
        if node in memo:
            continue
        if node in def_sizes:
            memo[node] = def_sizes[node]
            continue
        if not ready:
            stack.append((node, True))
            stack.extend((a, False) for a in node.args if a not in memo)
            continue
        kids = [memo[a] for a in node.args]
        # sums and products of sums and products are flattened by SymPy: no extra nesting
        flat = 0 if isinstance(node, sp.Add | sp.Mul) else 1
        memo[node] = (1 + sum(k[0] for k in kids), flat + max((k[1] for k in kids), default=0))
    return memo[expr]


def _size_error(what: str, size: tuple[int, int]) -> str | None:
    if size[0] > MAX_EXPANDED_NODES:
        return (f"{what} expands to an expression of {size[0]} nodes; at most {MAX_EXPANDED_NODES} are "
                "allowed (nested definitions that use each other several times grow exponentially)")
    if size[1] > MAX_EXPANDED_DEPTH:
        return (f"{what} expands to an expression nested {size[1]} levels deep; at most "
                f"{MAX_EXPANDED_DEPTH} are allowed")
    return None


def _definition_sizes(definitions: Mapping[str, sp.Basic],
                      symbols: Mapping[str, sp.Symbol]) -> dict[sp.Basic, tuple[int, int]]:
    """Expanded (nodes, depth) of each definition; raises DefinitionError on a cycle or beyond
    MAX_EXPANDED_NODES / MAX_EXPANDED_DEPTH, before anything is expanded."""
    sizes: dict[sp.Basic, tuple[int, int]] = {}
    for name in _definition_order(definitions):
        size = _expanded_size(definitions[name], sizes, {})
        problem = _size_error(f"definition {name!r}", size)
        if problem:
            raise DefinitionError(problem)
        sizes[symbols[name]] = size
    return sizes


class _Builder:
    """Turns loosely typed input (strings, SymPy, mappings) into a validated HybridSystem."""

    def __init__(self, name: str, states: Sequence[str], params: Mapping[str, object],
                 definitions: Mapping[str, ExprLike], source: str | None) -> None:
        self.name = name
        self.source = source
        if isinstance(states, str) or not isinstance(states, Sequence) or not states:
            raise ModelError(f"states must be a non-empty list of names, got {states!r}")
        self.states = tuple(_check_name("state", s) for s in states)
        if len(set(self.states)) != len(self.states):
            raise ModelError(f"duplicate state names in {list(self.states)}")
        if not isinstance(params, Mapping):
            raise ParameterError(f"parameters must be a mapping name -> value, got {params!r}")
        self.params: dict[str, float] = {}
        for key, value in params.items():
            _check_name("parameter", key)
            if key in self.states:
                raise ModelError(f"parameter {key!r} has the name of a state")
            self.params[key] = _check_param_value(key, value)
        if not isinstance(definitions, Mapping):
            raise DefinitionError(f"definitions must be a mapping name -> expression, got {definitions!r}")
        for key in definitions:
            _check_name("definition", key)
            if key in self.states or key in self.params:
                raise DefinitionError(f"definition {key!r} has the name of a state or parameter")
        names = [*self.states, *self.params, *definitions]
        self.symbols: dict[str, sp.Symbol] = {n: sp.Symbol(n, real=True) for n in names}
        self.definitions: dict[str, sp.Basic] = {
            key: self.expr(val, f"definitions.{key}") for key, val in definitions.items()
        }
        # raises on cycles and on definitions that expand beyond the stated size, before any expansion
        self.def_sizes = _definition_sizes(self.definitions, self.symbols)
        try:
            _expand_definitions(self.definitions, self.symbols)
        except RecursionError:
            raise DefinitionError("the definitions are nested too deeply to be substituted") from None

    def expr(self, value: object, field_name: str, *, allow_states: bool = True,
             comparison: bool = False) -> sp.Basic:
        symbols = self.symbols if allow_states else {
            k: v for k, v in self.symbols.items() if k in self.params
        }
        if isinstance(value, sp.Basic):
            known = {s.name: s for s in symbols.values()}
            subs = {}
            for s in value.free_symbols:
                name = getattr(s, "name", str(s))
                if name not in known:
                    raise UnknownSymbolError(f"{field_name}: unknown symbol {name!r} in {value} "
                                             f"(known: {', '.join(sorted(known))})")
                if s is not known[name]:
                    subs[s] = known[name]
            out = value.xreplace(subs) if subs else value
        else:
            out = parse_expression(value, symbols, source=self.source, field=field_name,
                                   allow_comparison=comparison)
        if getattr(self, "def_sizes", None):
            problem = _size_error(f"{field_name} (with its definitions substituted)",
                                  _expanded_size(out, self.def_sizes, {}))
            if problem:
                raise DefinitionError(problem)
        if comparison:
            if not isinstance(out, sp.StrictLessThan | sp.StrictGreaterThan):
                raise ModelError(f"{field_name}: a 'where' entry must be a strict inequality (< or >), "
                                 f"got {value!r}")
        elif isinstance(out, sp.core.relational.Relational | sp.logic.boolalg.BooleanFunction
                        | sp.logic.boolalg.BooleanAtom):
            raise ModelError(f"{field_name}: expected an expression, got the relation {value!r}")
        return out

    def component_map(self, mapping: object, field_name: str, error: type[ComponentError],
                      kind: str) -> tuple[sp.Basic, ...]:
        if not isinstance(mapping, Mapping):
            raise error(f"{field_name}: {kind} must be a mapping state -> expression, got {mapping!r}")
        extra = [k for k in mapping if k not in self.states]
        if extra:
            raise error(f"{field_name}: {kind} has components for {extra}, which are not states "
                        f"(states: {list(self.states)})")
        missing = [s for s in self.states if s not in mapping]
        if missing:
            raise error(f"{field_name}: {kind} omits state(s) {missing}; give one expression per state "
                        f"(write '{missing[0]} = \"{missing[0]}\"' to keep it unchanged)")
        return tuple(self.expr(mapping[s], f"{field_name}.{s}") for s in self.states)

    def guard(self, g: Guard | Mapping[str, Any], mode_name: str, mode_names: set[str]) -> Guard:
        if isinstance(g, Mapping):
            unknown = set(g) - {"name", "expr", "direction", "reset", "where", "target", "to"}
            if unknown:
                raise ModelError(f"guard in mode {mode_name!r}: unknown field(s) {sorted(unknown)}")
            g = Guard(name=g.get("name", ""), expr=g.get("expr"), direction=g.get("direction", "either"),
                      reset=g.get("reset"), where=g.get("where", ()), target=g.get("target", g.get("to")))
        if not isinstance(g, Guard):
            raise ModelError(f"guard in mode {mode_name!r} must be a Guard or a mapping, got {g!r}")
        gname = _check_name("guard", g.name)
        fname = f"guards.{gname}"
        if g.expr is None:
            raise ModelError(f"{fname}: missing 'expr'")
        if not isinstance(g.direction, str) or g.direction not in DIRECTIONS:
            raise DirectionError(f"{fname}.direction: {g.direction!r} is not one of 'rising', 'falling', "
                                 "'either'")
        expr = self.expr(g.expr, f"{fname}.expr")
        if g.reset is None:
            raise ResetComponentError(f"{fname}: missing 'reset' (one expression per state)")
        reset = self.component_map(g.reset, f"{fname}.reset", ResetComponentError, "reset")
        where_in = g.where
        if isinstance(where_in, str | sp.Basic):
            where_in = [where_in]
        if not isinstance(where_in, Iterable):
            raise ModelError(f"{fname}.where: expected a list of strict inequalities, got {where_in!r}")
        where = tuple(self.expr(w, f"{fname}.where[{i}]", comparison=True) for i, w in enumerate(where_in))
        target = mode_name if g.target is None else g.target
        if not isinstance(target, str) or target not in mode_names:
            raise ModeError(f"{fname}.to: target mode {target!r} does not exist "
                            f"(modes: {', '.join(sorted(mode_names))})")
        return Guard(name=gname, expr=expr, direction=g.direction, reset=reset, where=where, target=target)

    def averaging(self, data: Averaging | Mapping[str, Any] | None) -> Averaging | None:
        if data is None:
            return None
        if isinstance(data, Averaging):
            data = {"phase": data.phase, "slow": data.slow, "eps": data.eps, "fixed_point": data.fixed_point}
        phase = data.get("phase")
        if not isinstance(phase, str) or phase not in self.states:
            raise FixedPointSpecError(f"averaging.phase: {phase!r} is not a state (states: {list(self.states)})")
        slow = data.get("slow")
        if slow is None:
            slow = [s for s in self.states if s != phase]
        if isinstance(slow, str) or not isinstance(slow, Sequence):
            raise FixedPointSpecError(f"averaging.slow: expected a list of state names, got {slow!r}")
        slow = tuple(slow)
        if sorted((phase, *slow)) != sorted(self.states) or len(set(slow)) != len(slow):
            raise FixedPointSpecError(f"averaging: phase {phase!r} and slow states {list(slow)} must be the "
                                      f"states {list(self.states)}, each once")
        eps = data.get("eps")
        if not isinstance(eps, str) or eps not in self.params:
            raise FixedPointSpecError(f"averaging.eps: {eps!r} is not a parameter "
                                      f"(parameters: {', '.join(self.params) or 'none'})")
        fp_in = data.get("fixed_point")
        if not isinstance(fp_in, Mapping):
            raise FixedPointSpecError(f"averaging.fixed_point: expected a mapping state -> expression, "
                                      f"got {fp_in!r}")
        missing = [s for s in (phase, *slow) if s not in fp_in]
        if missing:
            raise FixedPointSpecError(f"averaging.fixed_point misses coordinate(s) {missing}")
        extra = [k for k in fp_in if k not in self.states]
        if extra:
            raise FixedPointSpecError(f"averaging.fixed_point has {extra}, which are not states")
        fp = {s: self.expr(fp_in[s], f"averaging.fixed_point.{s}", allow_states=False)
              for s in (phase, *slow)}
        return Averaging(phase=phase, slow=slow, eps=eps, fixed_point=MappingProxyType(fp))


def hybrid_system(
    *,
    name: str,
    states: Sequence[str],
    params: Mapping[str, float] | None = None,
    flow: Mapping[str, ExprLike] | None = None,
    guards: Sequence[Guard | Mapping[str, Any]] = (),
    modes: Sequence[Mode | Mapping[str, Any]] | None = None,
    definitions: Mapping[str, ExprLike] | None = None,
    averaging: Averaging | Mapping[str, Any] | None = None,
    description: str = "",
    source: str | None = None,
) -> HybridSystem:
    """Build and validate a :class:`HybridSystem`.

    Give either ``flow`` and ``guards`` (one mode, whose guards return to it unless they name a
    ``target``) or ``modes`` (a list of :class:`Mode`, each with its own flow and guards).
    Expressions may be strings in the model-file syntax or SymPy expressions.

    Parameters
    ----------
    name : str
        The model's name (used in messages; not part of the compiled code's key).
    states : sequence of str
        State names, in the order of the state vector.
    params : mapping str -> float, optional
        Parameter names and their default values.
    flow : mapping state name -> expression, optional
        The vector field of a single-mode system (one expression per state).
    guards : sequence of Guard or mapping, optional
        The guards of a single-mode system.
    modes : sequence of Mode or mapping, optional
        The modes of a multi-mode system (instead of ``flow`` and ``guards``).
    definitions : mapping str -> expression, optional
        Helper definitions usable in every expression (expanded where the numbers are needed).
    averaging : Averaging or mapping, optional
        Averaging data (``phase``, ``slow``, ``eps``, ``fixed_point``) for the analysis.
    description : str
        One line describing the model.
    source : str or None
        Where the model came from (a file name), shown in messages.

    Examples
    --------
    >>> ball = hybrid_system(name="ball", states=["h", "v"], params={"g": 9.81, "e": 0.8},
    ...     flow={"h": "v", "v": "-g"},
    ...     guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "-e*v"})])
    >>> ball.states
    ('h', 'v')
    """
    b = _Builder(name, states, params or {}, definitions or {}, source)
    if modes is None:
        if flow is None:
            raise FlowComponentError("a system needs a 'flow' (single mode) or 'modes'")
        modes_in: list[Mode] = [Mode(name=DEFAULT_MODE, flow=flow, guards=tuple(guards))]  # type: ignore[arg-type]
    else:
        if flow is not None or guards:
            raise ModelError("give either 'flow' and 'guards' (single mode) or 'modes', not both")
        modes_in = []
        for m in modes:
            if isinstance(m, Mapping):
                unknown = set(m) - {"name", "flow", "guards"}
                if unknown:
                    raise ModelError(f"mode {m.get('name')!r}: unknown field(s) {sorted(unknown)}")
                m = Mode(name=m.get("name", ""), flow=m.get("flow"), guards=tuple(m.get("guards", ())))
            modes_in.append(m)
    if not modes_in:
        raise ModeError("a system needs at least one mode")
    mode_names = [_check_name("mode", m.name) for m in modes_in]
    if len(set(mode_names)) != len(mode_names):
        raise ModeError(f"duplicate mode names {mode_names}")
    built: list[Mode] = []
    guard_names: set[str] = set()
    for m in modes_in:
        flow_exprs = b.component_map(m.flow, f"modes.{m.name}.flow" if modes is not None else "flow",
                                     FlowComponentError, "flow")
        gs = []
        for g in m.guards:
            gb = b.guard(g, m.name, set(mode_names))
            if gb.name in guard_names:
                raise ModelError(f"duplicate guard name {gb.name!r}")
            guard_names.add(gb.name)
            gs.append(gb)
        built.append(Mode(name=m.name, flow=flow_exprs, guards=tuple(gs)))
    avg = b.averaging(averaging)
    return HybridSystem(
        name=str(name),
        states=b.states,
        modes=tuple(built),
        params=MappingProxyType(dict(b.params)),
        definitions=MappingProxyType(dict(b.definitions)),
        averaging=avg,
        description=str(description),
        source=source,
        _symbols=MappingProxyType(dict(b.symbols)),
    )
