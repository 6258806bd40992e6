"""Write tests/simulation/reference/events.json: the events, segments and outputs of a few runs,
read through the record objects (``tr.events[i].t``, ``tr.segments[j].x``, ...), as digests.

The file was written by the code that built every event and segment object at the end of a run
(before results were stored as arrays); tests/simulation/test_event_storage.py recomputes the same
digests with the current code and requires them equal, bit for bit. Regenerate only together with
tests/engine/golden/golden.json, when a step sequence changes for a stated reason.

Arrays are hashed as little-endian float64 / int64 bytes (sha256); the JSON and CSV outputs as
their text; a few event times are also kept as ``float.hex`` so that a difference is readable.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

import hybavg
from hybavg._json import json_safe

# (key, model, x0, keyword arguments of simulate)
CASES: list[tuple[str, str, dict[str, float], dict[str, Any]]] = [
    ("ball/elastic/1000", "bouncing-ball", {"h": 1.0, "v": 0.0},
     {"params": {"e": 1.0}, "t_max": 1e12, "max_events": 1000, "max_steps": 100_000}),
    ("ball/elastic/t_max", "bouncing-ball", {"h": 1.0, "v": 0.0}, {"params": {"e": 1.0}, "t_max": 9.5}),
    ("ball/zeno", "bouncing-ball", {"h": 1.0, "v": 0.0}, {"t_max": 10.0}),
    ("ball/no-events", "bouncing-ball", {"h": 1.0, "v": 0.0}, {"t_max": 0.2}),
    ("ball/until", "bouncing-ball", {"h": 1.0, "v": 0.0}, {"t_max": 10.0, "until": "impact"}),
    ("ball/rk45", "bouncing-ball", {"h": 1.0, "v": 0.5},
     {"t_max": 2.0, "method": "RK45", "rtol": 1e-7, "atol": 1e-10}),
    ("hopper-physical", "hopper-physical", {"z": 1.0, "zdot": -2.0}, {"t_max": 2.0, "rtol": 1e-10, "atol": 1e-12}),
    ("hopper-physical/until", "hopper-physical", {"z": 1.0, "zdot": -2.0}, {"t_max": 2.0, "until": "touchdown"}),
    ("hopper", "hopper", {"psi": 0.0, "a": 0.05}, {"t_max": 1.0, "samples_per_step": 16}),
    ("counterexample", "counterexample", {"x1": 0.0, "x2": 0.3}, {"t_max": 5.5}),
]


def digest(a: Any, dtype: Any = np.float64) -> str:
    """sha256 of an array's values as little-endian ``dtype`` bytes."""
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.dtype(dtype).newbyteorder("<")))
    return hashlib.sha256(arr.tobytes()).hexdigest()


def text_digest(s: str) -> str:
    return hashlib.sha256(s.encode("utf-8")).hexdigest()


def describe(tr: hybavg.HybridTrajectory) -> dict[str, Any]:
    """What the record objects say, hashed; read only through the public result API."""
    ev = list(tr.events)
    n = len(tr.state_names)
    segs = list(tr.segments)
    d: dict[str, Any] = {
        "status": tr.status.value,
        "n_events": tr.n_events,
        "len_events": len(ev),
        "len_segments": len(segs),
        "first_event_times": [float(e.t).hex() for e in ev[:3]],
        "last_event_times": [float(e.t).hex() for e in ev[-3:]],
        "event_t": digest([e.t for e in ev]),
        "event_guard": [e.guard for e in ev][:5] + sorted({e.guard for e in ev}),
        "event_guard_index": digest([e.guard_index for e in ev], np.int64),
        "event_modes": text_digest("\n".join(f"{e.guard}:{e.mode_from}:{e.mode_to}" for e in ev)),
        "event_x_minus": digest(np.array([e.x_minus for e in ev]).reshape(-1, n)),
        "event_x_plus": digest(np.array([e.x_plus for e in ev]).reshape(-1, n)),
        "event_times": digest(tr.event_times),
        "segment_lengths": digest([len(s.t) for s in segs], np.int64),
        "segment_modes": text_digest("\n".join(f"{s.mode}:{s.mode_index}" for s in segs)),
        "segment_t": digest(np.concatenate([s.t for s in segs]) if segs else np.empty(0)),
        "segment_x": digest(np.concatenate([s.x for s in segs]) if segs else np.empty((0, n))),
        "t": digest(tr.t),
        "x": digest(tr.x),
        "t_final": float(tr.t_final).hex(),
        "x_final": digest(tr.x_final),
        "json": text_digest(json.dumps(json_safe(tr.to_dict()), indent=2, allow_nan=False)),
        "json_samples": text_digest(json.dumps(json_safe(tr.to_dict(samples=True)), indent=2, allow_nan=False)),
        "csv": text_digest(repr(tr.to_csv_rows())),
    }
    return d


def reference() -> dict[str, Any]:
    return {key: describe(hybavg.simulate(model, x0, **kw)) for key, model, x0, kw in CASES}


def main() -> None:
    out = Path(__file__).parent / "events.json"
    out.write_text(json.dumps(reference(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
