"""The seed paper's figures from a recording, and what the network cost.

``write_paper_figures``: e^x(t) and e^y(t) (paper Figs. 2-3) with the closed form
e(0)·exp(−k t) of each follower's own gains dashed over them (MATH.md, Theorem 1), e^θ(t),
|e|(t) on a log scale (so sub-millimetre transients show), and the trajectories (Fig. 4)
with pose arrows at regular times, end markers and the followers' desired points.
``write_network_figures``: latency CDFs, of each kind the log holds, and the leader age.

Lengths are in mm in every figure (as in the tables), angles in rad, and each robot has
the same colour in every figure. Formation changes are marked on every time axis.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from supervisor.offline.series import LoadedLog, RobotSeries

__all__ = [
    "ARROWS",
    "M_TO_MM",
    "change_times_s",
    "closed_form_error_m",
    "robot_colours",
    "write_network_figures",
    "write_paper_figures",
]

M_TO_MM = 1000.0
ARROWS = 8
"""Pose arrows drawn along each trajectory, at regular times."""
_DPI = 120
_LOG_FLOOR_MM = 1e-9
"""Smallest |e| a log-scale figure shows (an exact zero has no logarithm)."""

Array = NDArray[np.float64]


def _measured(ax: Axes, t: Array, y: Array, colour: str, label: str) -> None:
    # Wide and pale, so that the closed form drawn thin and dashed on top shows where the
    # two agree (the ideal run agrees to about 1e-11 m).
    ax.plot(t, y, color=colour, label=label, linewidth=3.0, alpha=0.45)


def _closed(ax: Axes, t: Array, y: Array, colour: str, label: str | None) -> None:
    ax.plot(t, y, color=colour, label=label, linestyle="--", linewidth=1.2, zorder=3)


def robot_colours(robot_ids: list[str]) -> dict[str, str]:
    """One colour per robot, the same in every figure: the robots in id order take the
    colours of matplotlib's ``tab10`` cycle (then ``tab20``) in turn."""
    cycle = [matplotlib.colors.to_hex(c) for c in plt.get_cmap("tab10").colors]  # type: ignore[attr-defined]
    cycle += [matplotlib.colors.to_hex(c) for c in plt.get_cmap("tab20").colors]  # type: ignore[attr-defined]
    return {rid: cycle[k % len(cycle)] for k, rid in enumerate(sorted(robot_ids))}


def closed_form_error_m(time_s: Array, t0_s: float, e0_m: float, gain_per_s: float) -> Array:
    """e(t) = e(t0)·exp(−k (t − t0)), the law's exact error decay (MATH.md), ``(n,)``."""
    return e0_m * np.exp(-gain_per_s * (time_s - t0_s))


def change_times_s(log: LoadedLog) -> list[float]:
    """Sim times at which a formation change starts: the commands the log holds, else the
    scenario's own schedule; sorted, each once."""
    times = {c.start_s for c in log.commands}
    if not times and log.scenario is not None:
        times = {c.at_s for c in log.scenario.commands}
    return sorted(times)


def _followers(log: LoadedLog) -> list[str]:
    return sorted(r for r, s in log.robots.items() if s.leader_id is not None)


def _ordered(s: RobotSeries) -> NDArray[np.intp]:
    return np.argsort(s.sim_time_s, kind="stable")


def _gains(log: LoadedLog, robot_id: str) -> tuple[float, float] | None:
    scenario = log.scenario
    if scenario is None or robot_id not in {r.id for r in scenario.robots}:
        return None
    gains = scenario.robot_by_id(robot_id).physical(scenario.robot).gains
    return float(gains[0]), float(gains[1])


def _first_error(s: RobotSeries) -> tuple[float, Array] | None:
    """(t0, e(t0)) of the first state with an error, as ``[ex_m, ey_m, etheta_rad]``."""
    order = _ordered(s)
    finite = order[~np.isnan(s.error[order, 0])]
    if finite.size == 0:
        return None
    return float(s.sim_time_s[finite[0]]), s.error[finite[0]]


def _mark_changes(ax: Axes, times_s: list[float]) -> None:
    for k, t in enumerate(times_s):
        ax.axvline(t, color="0.45", linestyle=":", linewidth=1.0,
                   label="formation change" if k == 0 else None)


def _finish(fig: Figure, ax: Axes, path: Path) -> Path:
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _error_figure(log: LoadedLog, out: Path, axis: int, name: str, label: str,
                  colours: dict[str, str]) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    closed_drawn = False
    for rid in _followers(log):
        s = log.robots[rid]
        order = _ordered(s)
        t = s.sim_time_s[order]
        _measured(ax, t, M_TO_MM * s.error[order, axis], colours[rid], rid)
        first, gains = _first_error(s), _gains(log, rid)
        if first is not None and gains is not None and t.size:
            t0, e0 = first
            grid = np.linspace(t0, float(t[-1]), 400)
            _closed(ax, grid, M_TO_MM * closed_form_error_m(grid, t0, float(e0[axis]),
                                                            gains[axis]),
                    colours[rid], None if closed_drawn else "e(0)·exp(−k t)")
            closed_drawn = True
    _mark_changes(ax, change_times_s(log))
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{label} (mm)")
    ax.set_title(f"{label} of each follower; dashed: the closed form for its own gains")
    return _finish(fig, ax, out / name)


def _heading_figure(log: LoadedLog, out: Path, colours: dict[str, str]) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for rid in _followers(log):
        s = log.robots[rid]
        order = _ordered(s)
        ax.plot(s.sim_time_s[order], s.error[order, 2], color=colours[rid], label=rid)
    _mark_changes(ax, change_times_s(log))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("$e^\\theta$ (rad)")
    ax.set_title("$e^\\theta = \\theta_j - \\theta_i$ of each follower")
    return _finish(fig, ax, out / "error_theta.png")


def _log_norm_figure(log: LoadedLog, out: Path, colours: dict[str, str]) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    closed_drawn = False
    for rid in _followers(log):
        s = log.robots[rid]
        order = _ordered(s)
        t = s.sim_time_s[order]
        norm_mm = M_TO_MM * np.hypot(s.error[order, 0], s.error[order, 1])
        _measured(ax, t, np.maximum(norm_mm, _LOG_FLOOR_MM), colours[rid], rid)
        first, gains = _first_error(s), _gains(log, rid)
        if first is not None and gains is not None and t.size:
            t0, e0 = first
            grid = np.linspace(t0, float(t[-1]), 400)
            closed = np.hypot(closed_form_error_m(grid, t0, float(e0[0]), gains[0]),
                              closed_form_error_m(grid, t0, float(e0[1]), gains[1]))
            _closed(ax, grid, np.maximum(M_TO_MM * closed, _LOG_FLOOR_MM), colours[rid],
                    None if closed_drawn else "closed form")
            closed_drawn = True
    _mark_changes(ax, change_times_s(log))
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|e| = |($e^x$, $e^y$)| (mm, log scale)")
    ax.set_title("position error of each follower, log scale")
    return _finish(fig, ax, out / "error_norm_log.png")


def _desired_points_m(log: LoadedLog, s: RobotSeries, rows: NDArray[np.intp]) -> Array:
    """Where the follower's look-ahead point should be at the states ``rows``: its
    leader's recorded position plus R(θ_i)·l*·(cos φ*, sin φ*); ``(n, 2)`` world m, NaN
    where the leader's state of the same sim time is not in the log."""
    out = np.full((rows.size, 2), np.nan)
    lead = log.robots.get(s.leader_id or "")
    if lead is None or lead.sim_time_s.size == 0:
        return out
    lead_order = _ordered(lead)
    lead_t = lead.sim_time_s[lead_order]
    at = np.clip(np.searchsorted(lead_t, s.sim_time_s[rows]), 0, lead_t.size - 1)
    same = np.isclose(lead_t[at], s.sim_time_s[rows], atol=1e-9)
    pose = lead.pose[lead_order[at]]
    l_m, phi = s.reference[rows, 0], s.reference[rows, 1]
    angle = pose[:, 2] + phi
    desired = pose[:, :2] + np.stack([l_m * np.cos(angle), l_m * np.sin(angle)], axis=-1)
    out[same] = desired[same]
    return out


def _trajectory_figure(log: LoadedLog, out: Path, colours: dict[str, str]) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 5.0), layout="constrained")
    desired_drawn = False
    for rid in sorted(log.robots):
        s = log.robots[rid]
        order = _ordered(s)
        if order.size == 0:
            continue
        colour = colours[rid]
        xy_mm = M_TO_MM * s.pose[order, :2]
        ax.plot(xy_mm[:, 0], xy_mm[:, 1], "-" if s.leader_id is None else "--", color=colour,
                label=rid)
        ax.plot(*xy_mm[0], "o", color=colour, markersize=4)
        ax.plot(*xy_mm[-1], "s", color=colour, markersize=5)
        picks = order[np.linspace(0, order.size - 1, ARROWS).round().astype(int)]
        theta = s.pose[picks, 2]
        ax.quiver(M_TO_MM * s.pose[picks, 0], M_TO_MM * s.pose[picks, 1], np.cos(theta),
                  np.sin(theta), color=colour, angles="xy", scale=18, width=0.005,
                  zorder=3)
        if s.leader_id is not None:
            desired = M_TO_MM * _desired_points_m(log, s, picks)
            ax.plot(desired[:, 0], desired[:, 1], "x", color=colour, markersize=6,
                    label="desired point" if not desired_drawn else None)
            desired_drawn = True
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("trajectories (leaders solid, followers dashed): ● start, ■ end,\n"
                 f"→ heading at {ARROWS} regular times, × desired look-ahead point",
                 fontsize="medium")
    return _finish(fig, ax, out / "trajectories.png")


def write_paper_figures(log: LoadedLog, out_dir: str | Path) -> list[Path]:
    """Write error_x.png, error_y.png (paper Figs. 2-3), error_theta.png,
    error_norm_log.png and trajectories.png (Fig. 4) into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    colours = robot_colours(list(log.robots))
    return [
        _error_figure(log, out, 0, "error_x.png", "$e^x$", colours),
        _error_figure(log, out, 1, "error_y.png", "$e^y$", colours),
        _heading_figure(log, out, colours),
        _log_norm_figure(log, out, colours),
        _trajectory_figure(log, out, colours),
    ]


def _cdf(ax: Axes, values_ms: Array, colour: str, label: str) -> None:
    lat = np.sort(values_ms)
    ax.plot(lat, np.arange(1, lat.size + 1) / lat.size, color=colour, label=label)


def write_network_figures(log: LoadedLog, out_dir: str | Path) -> list[Path]:
    """latency_cdf.png (sender stamp to recorder per robot, and, when followers used
    leader states, leader stamp to the follower's tick per link) and leader_age.png (age
    over time)."""
    from supervisor.offline.latency import leader_age_ms

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    colours = robot_colours(list(log.robots))
    links = [rid for rid in _followers(log) if (leader_age_ms(log.robots[rid])[1]).any()]
    panels = 2 if links else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.4 * panels, 4.0), layout="constrained",
                             squeeze=False)
    ax = axes[0, 0]
    for rid in sorted(log.robots):
        topic = log.topics.get(log.robots[rid].topic)
        if topic is None or topic.log_time_ns.size == 0:
            continue
        _cdf(ax, (topic.log_time_ns - topic.publish_time_ns) / 1e6, colours[rid], rid)
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlabel("sender's stamp to the recorder's receipt (ms)")
    ax.set_ylabel("share of messages")
    ax.set_title("latency of each robot's states, sender to recorder")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    if links:
        ax = axes[0, 1]
        for rid in links:
            s = log.robots[rid]
            age, used = leader_age_ms(s)
            _cdf(ax, age[used], colours[rid], f"{s.leader_id} → {rid}")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlabel("leader's stamp to the follower's tick that used it (ms)")
        ax.set_ylabel("share of control steps")
        ax.set_title("leader to follower, per link (age of the state used)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", fontsize="small")
    fig.savefig(out / "latency_cdf.png", dpi=_DPI)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for rid in _followers(log):
        s = log.robots[rid]
        age, used = leader_age_ms(s)
        order = np.argsort(s.sim_time_s[used], kind="stable")
        ax.plot(s.sim_time_s[used][order], age[used][order], color=colours[rid],
                label=f"{s.leader_id} → {rid}", linewidth=0.8)
    _mark_changes(ax, change_times_s(log))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("age of the leader state used (ms)")
    ax.set_title("information age at each control step, per link")
    return [out / "latency_cdf.png", _finish(fig, ax, out / "leader_age.png")]
