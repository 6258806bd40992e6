"""Mutation testing of hybavg's formulas and event code, outside CI (docs/testing.md).

The mutants are mutmut's (``mutmut.list_mutations`` / ``mutmut.mutate``: operators, comparisons,
numbers, keywords, ...); they are run by a forking runner instead of mutmut's own, which starts a
fresh interpreter per mutant (15 s of imports and engine loading here, before any test). The
parent imports hybavg and loads the compiled engine once; each mutant runs in a forked child
that executes the mutated module source and swaps the code of every changed function (and every
changed module constant) in place, so that names imported elsewhere see the mutant too, then runs
the given tests with pytest (-x). A mutant that changes nothing this can swap (an enum value, a
class attribute) is counted as not applied. Killed: the tests failed (or timed out); survived:
they passed.

    python tests/mutation/run_mutants.py src/hybavg/stability.py --tests tests/averaging/test_formula_mutants.py \
        --sample 40 --seed 1 --budget 600

Requires mutmut 2.x in the environment (not a dependency of hybavg).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import os
import random
import signal
import time
import types

import mutmut


def mutation_ids(path: str) -> tuple[str, list]:
    src = open(path, encoding="utf-8").read()
    return src, list(mutmut.list_mutations(mutmut.Context(source=src, filename=path)))


def mutated(src: str, path: str, mid: object) -> str | None:
    """The source with mutation ``mid`` (each call parses the file again: only for the chosen ones)."""
    new, n = mutmut.mutate(mutmut.Context(source=src, mutation_id=mid, filename=path))
    return new if n and new != src else None


def _swap_function(old: types.FunctionType, new: types.FunctionType) -> bool:
    if old.__code__ == new.__code__ and old.__defaults__ == new.__defaults__:
        return False
    if old.__code__.co_freevars != new.__code__.co_freevars:
        return False
    old.__code__ = new.__code__
    old.__defaults__ = new.__defaults__
    old.__kwdefaults__ = new.__kwdefaults__
    return True


def _unwrap(v: object) -> object:
    return getattr(v, "__func__", v)


def apply(module: types.ModuleType, source: str, path: str) -> bool:
    """Execute the mutated source and swap what changed into ``module``; True if anything did."""
    ns: dict[str, object] = {"__name__": module.__name__, "__file__": path, "__package__": module.__package__}
    exec(compile(source, path, "exec"), ns)
    changed = False
    for k, v in ns.items():
        old = module.__dict__.get(k)
        if isinstance(v, types.FunctionType) and isinstance(old, types.FunctionType):
            changed |= _swap_function(old, v)
        elif isinstance(v, type) and isinstance(old, type):
            for name, attr in vars(v).items():
                a, b = _unwrap(vars(old).get(name)), _unwrap(attr)
                if isinstance(a, types.FunctionType) and isinstance(b, types.FunctionType):
                    changed |= _swap_function(a, b)
                elif isinstance(a, property) and isinstance(b, property) and a.fget and b.fget:
                    changed |= _swap_function(a.fget, b.fget)  # type: ignore[arg-type]
        elif isinstance(v, int | float | str | tuple | frozenset) and not isinstance(v, bool | type) \
                and k in module.__dict__ and old != v:
            module.__dict__[k] = v
            changed = True
    return changed


def run_one(module: types.ModuleType, source: str, path: str, tests: list[str], timeout: float) -> str:
    pid = os.fork()
    if pid == 0:  # child
        code = 3
        try:
            if not apply(module, source, path):
                os._exit(4)
            import pytest

            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", "-p", "no:randomly", *tests]))
        except BaseException:
            code = 2
        os._exit(0 if code == 0 else (4 if code == 4 else 1))
    t0 = time.monotonic()
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            rc = os.waitstatus_to_exitcode(status)
            return {0: "survived", 4: "not applied"}.get(rc, "killed")
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "killed (timeout)"
        time.sleep(0.05)


def recheck(module: types.ModuleType, original: str, allm: list, args: argparse.Namespace) -> None:
    with open(args.recheck, encoding="utf-8") as fh:
        data = json.load(fh)
    t_start = time.monotonic()
    for r in data["results"]:
        if r["result"] != "survived" or time.monotonic() - t_start > args.budget:
            continue
        src = mutated(original, args.path, allm[r["index"]])
        if src is None:
            continue
        res = run_one(module, src, args.path, args.tests, args.timeout)
        r["result"] = "killed (wider tests)" if res.startswith("killed") else res
        print(f"{r['result']:>20}  line {r['line']}: {r['mutant'][:90]}", flush=True)
    data["recheck_tests"] = args.tests
    with open(args.json or args.recheck, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path")
    ap.add_argument("--tests", nargs="+", required=True)
    ap.add_argument("--sample", type=int, default=0, help="run this many mutants, drawn with --seed (0: all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--budget", type=float, default=600.0, help="seconds for the whole file")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per mutant")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--recheck", help="a --json file of an earlier run: run only its survivors, against --tests "
                                      "(a wider set), and write the updated results to --json")
    args = ap.parse_args()
    modname = args.path.replace(os.sep, "/").split("src/", 1)[1][:-3].replace("/", ".")
    module = importlib.import_module(modname)
    import hybavg  # load the engine once, in the parent

    hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=1.0)
    hybavg.return_map("hopper")(0.05)
    original, allm = mutation_ids(args.path)
    if args.recheck:
        recheck(module, original, allm, args)
        return
    chosen = list(range(len(allm)))
    if args.sample and args.sample < len(allm):
        chosen = sorted(random.Random(args.seed).sample(chosen, args.sample))
    results = []
    t_start = time.monotonic()
    for i in chosen:
        if time.monotonic() - t_start > args.budget:
            break
        mid = allm[i]
        src = mutated(original, args.path, mid)
        if src is None:
            continue
        res = run_one(module, src, args.path, args.tests, args.timeout)
        new_line = src.splitlines()[mid.line_number].strip()
        results.append({"index": i, "line": mid.line_number + 1, "text": mid.line.strip(), "mutant": new_line,
                        "result": res})
        print(f"{res:>16}  line {mid.line_number + 1}: {mid.line.strip()[:70]}  ->  {new_line[:70]}", flush=True)
    applied = [r for r in results if r["result"] != "not applied"]
    killed = sum(r["result"].startswith("killed") for r in applied)
    print(f"{args.path}: {len(allm)} mutants, {len(results)} run, {len(applied)} applied, {killed} killed "
          f"({100.0 * killed / max(1, len(applied)):.0f}%), {time.monotonic() - t_start:.0f} s", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"path": args.path, "total": len(allm), "results": results}, fh, indent=1)


if __name__ == "__main__":
    main()
