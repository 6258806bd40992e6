"""Plots of simulation results (matplotlib is imported inside the functions).

Every function takes ``ax=None`` (then it draws on ``plt.gca()``), draws on that Axes, returns it,
and never calls ``plt.show()`` or touches global rcParams.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from .simulate import HybridTrajectory

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: HybridTrajectory, states: Sequence[str] | None = None, *, ax: Axes | None = None,
                    events: bool = True, shade_modes: bool = True, **line_kw: Any) -> Axes:
    """States against time, with event markers and one shade per mode.

    Parameters
    ----------
    traj : HybridTrajectory
        Result of :func:`hybavg.simulate`.
    states : sequence of str, optional
        Which states to draw (default: all).
    ax : matplotlib Axes, optional
        Where to draw (default: the current Axes).
    events : bool
        Mark every event: x_minus with an ``x`` marker, x_plus with an ``o`` marker, and a thin
        vertical line at its time.
    shade_modes : bool
        Shade the time span of each flow segment with a colour per mode (only when the model has
        more than one mode).
    **line_kw
        Passed to ``ax.plot`` for the state curves.

    Returns
    -------
    matplotlib.axes.Axes
    """
    import matplotlib.pyplot as plt

    ax = plt.gca() if ax is None else ax
    names = list(traj.state_names) if states is None else list(states)
    for nm in names:
        if nm not in traj.state_names:
            raise ValueError(f"no state {nm!r} (states: {', '.join(traj.state_names)})")
    idx = [traj.state_names.index(nm) for nm in names]
    colors = {}
    for k, i in enumerate(idx):
        lines = None
        for seg in traj.segments:
            if len(seg.t) == 0:
                continue
            kw = dict(line_kw)
            if lines is not None:
                kw["color"] = lines.get_color()
                kw.pop("label", None)
            else:
                kw.setdefault("label", names[k])
            (ln,) = ax.plot(seg.t, seg.x[:, i], **kw)
            if lines is None:
                lines = ln
                colors[i] = ln.get_color()
        if events and traj.events:
            te = [e.t for e in traj.events]
            ax.plot(te, [e.x_minus[i] for e in traj.events], linestyle="none", marker="x",
                    color=colors.get(i), label="_x_minus")
            ax.plot(te, [e.x_plus[i] for e in traj.events], linestyle="none", marker="o", fillstyle="none",
                    color=colors.get(i), label="_x_plus")
    if events:
        for e in traj.events:
            ax.axvline(e.t, color="0.6", linewidth=0.5, zorder=0)
    if shade_modes and len(traj.mode_names) > 1:
        cycle = ["#d0e4f5", "#f5e2d0", "#d8f0d0", "#eed8f0", "#f0efd0"]
        seen: set[str] = set()
        for seg in traj.segments:
            if len(seg.t) < 2:
                continue
            label = f"mode {seg.mode}" if seg.mode not in seen else "_nolegend_"
            seen.add(seg.mode)
            ax.axvspan(seg.t[0], seg.t[-1], color=cycle[seg.mode_index % len(cycle)], alpha=0.6,
                       zorder=-1, linewidth=0, label=label)
    if traj.status.value == "zeno" and traj.zeno_time is not None:
        ax.axvline(traj.zeno_time, color="k", linestyle=":", linewidth=1, label="Zeno time")
    ax.set_xlabel("t")
    ax.set_ylabel(", ".join(names))
    ax.set_title(f"{traj.model}: {traj.status.value}, {traj.n_events} events")
    ax.legend(loc="best", fontsize="small")
    return ax
