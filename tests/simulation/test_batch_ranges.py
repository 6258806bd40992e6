"""The ranges a batch hands to its threads (return_map.batch_ranges): every task once, in order, within
the bounds; on several threads guided (shrinking towards the end); and the results of a batch are the
same bits for any number of threads."""

from __future__ import annotations

import numpy as np
import pytest

import hybavg
from hybavg.return_map import _BATCH_UNIT_MAX, _BATCH_UNIT_MIN, batch_ranges, run_batch


@pytest.mark.parametrize("M", [1, 15, 16, 17, 100, 1000, 10_000, 123_457])
@pytest.mark.parametrize("nw", [1, 2, 3, 8])
def test_every_task_once_in_order_within_bounds(M: int, nw: int) -> None:
    r = batch_ranges(M, nw)
    assert r[0][0] == 0 and r[-1][1] == M
    assert all(a[1] == b[0] for a, b in zip(r, r[1:], strict=False))
    sizes = np.array([q1 - q0 for q0, q1 in r])
    assert sizes.min() >= 1 and sizes.max() <= _BATCH_UNIT_MAX
    assert np.all(sizes[:-1] >= min(_BATCH_UNIT_MIN, M))   # only the last range may be short
    if nw > 1:
        assert np.all(np.diff(sizes[:-1]) <= 0)                # guided: never growing
        # each range at most 1/(4 nw) of what was left (rounded up), unless at the lower bound
        left = M - np.array([q0 for q0, _ in r])
        assert np.all((sizes <= -(-left // (4 * nw))) | (sizes <= _BATCH_UNIT_MIN))


def test_the_tail_is_short_on_two_threads() -> None:
    """10,000 tasks on 2 threads: the last ranges are of the lower bound, not a tenth of the batch."""
    sizes = [q1 - q0 for q0, q1 in batch_ranges(10_000, 2)]
    assert sizes[0] == 1250 and max(sizes[-4:]) <= _BATCH_UNIT_MIN


def test_batch_bits_do_not_depend_on_threads() -> None:
    P = hybavg.return_map("hopper")
    k = np.linspace(0.2, 0.8, 333)
    a = 1.25 * k / 10.0
    runs = [P.batch(a[:, None], {"k": k}, jacobian=True, workers=w) for w in (1, 2, 3)]
    for r in runs[1:]:
        assert np.array_equal(r.values, runs[0].values) and np.array_equal(r.jacobians, runs[0].jacobians)
        assert np.array_equal(r.status, runs[0].status)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_progress_counts_every_task_once(workers: int) -> None:
    P = hybavg.return_map("hopper")
    k = np.linspace(0.2, 0.8, 500)
    seen: list[int] = []
    res = P.batch((1.25 * k / 10.0)[:, None], {"k": k}, workers=workers, progress=seen.append)
    assert sum(seen) == 500 and all(n > 0 for n in seen)
    assert len(seen) == len(batch_ranges(500, workers))
    assert res.success


def test_an_interrupt_in_progress_stops_the_batch() -> None:
    """Ctrl-C reaches the calling thread between its ranges (here raised by the progress callback):
    the batch stops taking ranges, the other threads finish theirs, and the interrupt propagates;
    the tasks of the ranges not taken are left as they were."""
    P = hybavg.return_map("hopper")
    M = 20_000
    k = np.full(M, 0.4)
    U = (1.25 * k / 10.0)[:, None]
    PP = P._param_matrix({"k": k})
    out_U, out_J, out_X = np.full((M, 1), np.nan), np.full((M, 1, 1), np.nan), np.full((M, 2), np.nan)
    info, status = np.zeros((M, 6)), np.full(M, -1, dtype=np.int64)
    calls = []

    def progress(n: int) -> None:
        calls.append(n)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(P._md, 0, U, P._compiled.kernel_params(PP), P._icfg, P._fcfg, P.reference, False, 1.0, 0,
                  out_U, out_J, out_X, info, status, workers=2, progress=progress)
    done = np.isfinite(out_U[:, 0])
    assert len(calls) == 1
    # whole ranges were run, and not all of them (the caller's first range is an eighth of the batch)
    ranges = batch_ranges(M, 2)
    assert all(done[q0:q1].all() or not done[q0:q1].any() for q0, q1 in ranges)
    assert 0 < done.sum() < M and done[:ranges[0][1]].all()
    assert np.array_equal(done, status == 0)
