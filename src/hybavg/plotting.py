"""Plots of simulation results (matplotlib is imported inside the functions).

Every function takes ``ax=None`` (then it draws on ``plt.gca()``), draws on that Axes, returns it,
and never calls ``plt.show()`` or touches global rcParams.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .simulate import HybridTrajectory

__all__ = ["TrajectoryPlot", "plot_states", "plot_trajectory"]


@dataclass(frozen=True)
class TrajectoryPlot:
    """What :func:`plot_states` drew: the figure and one Axes per state (in the order asked for)."""

    figure: Figure
    axes: tuple[Axes, ...]
    states: tuple[str, ...]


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
        if events and traj.n_events:
            te = traj.event_times
            ax.plot(te, traj.event_x_minus[:, i], linestyle="none", marker="x",
                    color=colors.get(i), label="_x_minus")
            ax.plot(te, traj.event_x_plus[:, i], linestyle="none", marker="o", fillstyle="none",
                    color=colors.get(i), label="_x_plus")
    if events:
        for te in traj.event_times.tolist():
            ax.axvline(te, color="0.6", linewidth=0.5, zorder=0)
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


def plot_states(traj: HybridTrajectory, states: Sequence[str] | None = None, *, fig: Figure | None = None,
                events: bool = True, shade_modes: bool = True, **line_kw: Any) -> TrajectoryPlot:
    """One panel per state against a shared time axis (states of different scales stay readable).

    Parameters
    ----------
    traj : HybridTrajectory
        Result of :func:`hybavg.simulate`.
    states : sequence of str, optional
        Which states to draw, one panel each (default: all).
    fig : matplotlib Figure, optional
        Figure to draw into (it is cleared); default: a new figure sized for the number of panels.
    events, shade_modes, **line_kw
        As for :func:`plot_trajectory`, which draws each panel.

    Returns
    -------
    TrajectoryPlot
        The figure, the Axes (top to bottom) and the state names.
    """
    import matplotlib.pyplot as plt

    names = list(traj.state_names) if states is None else list(states)
    if not names:
        raise ValueError("no states to plot")
    if fig is None:
        fig = plt.figure(figsize=(8.0, 1.2 + 1.9 * len(names)))
    else:
        fig.clear()
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, name) in enumerate(zip(axes, names, strict=True)):
        plot_trajectory(traj, [name], ax=ax, events=events, shade_modes=shade_modes, **line_kw)
        ax.set_title("")
        ax.set_ylabel(name)
        if k < len(names) - 1:
            ax.set_xlabel("")
        legend = ax.get_legend()
        if legend is not None and k > 0:
            legend.remove()
    axes[0].set_title(f"{traj.model}: {traj.status.value}, {traj.n_events} events")
    fig.align_ylabels(list(axes))
    return TrajectoryPlot(figure=fig, axes=tuple(axes), states=tuple(names))
