"""The seed paper's figures from a recording: e^x(t), e^y(t) and the trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np

from supervisor.offline.series import LoadedLog

__all__ = ["write_network_figures", "write_paper_figures"]


def _followers(log: LoadedLog) -> list[str]:
    return sorted(r for r, s in log.robots.items() if s.leader_id is not None)


def write_paper_figures(log: LoadedLog, out_dir: str | Path) -> list[Path]:
    """Write error_x.png, error_y.png (paper Figs. 2-3) and trajectories.png (Fig. 4)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for axis, name, label in ((0, "error_x.png", "$e^x$"), (1, "error_y.png", "$e^y$")):
        fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
        for rid in _followers(log):
            s = log.robots[rid]
            order = np.argsort(s.sim_time_s, kind="stable")
            ax.plot(s.sim_time_s[order], 100.0 * s.error[order, axis], label=rid)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{label} (cm)")
        ax.set_title(f"{label} of each follower")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(out / name)
    fig, ax = plt.subplots(figsize=(6.4, 5.0), layout="constrained")
    for rid in sorted(log.robots):
        s = log.robots[rid]
        order = np.argsort(s.sim_time_s, kind="stable")
        style = "-" if s.leader_id is None else "--"
        ax.plot(s.pose[order, 0], s.pose[order, 1], style, label=rid)
        if order.size:
            ax.plot(s.pose[order[0], 0], s.pose[order[0], 1], "o", color=ax.lines[-1].get_color(),
                    markersize=4)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("trajectories (leaders solid, followers dashed; dots mark the start)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.savefig(out / "trajectories.png", dpi=120)
    plt.close(fig)
    written.append(out / "trajectories.png")
    return written


def write_network_figures(log: LoadedLog, out_dir: str | Path) -> list[Path]:
    """latency_cdf.png (per robot-state link) and leader_age.png (age over time)."""
    from supervisor.offline.latency import leader_age_ms

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for rid in sorted(log.robots):
        topic = log.topics.get(log.robots[rid].topic)
        if topic is None or topic.log_time_ns.size == 0:
            continue
        lat = np.sort((topic.log_time_ns - topic.publish_time_ns) / 1e6)
        ax.plot(lat, np.arange(1, lat.size + 1) / lat.size, label=rid)
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlabel("latency, sender stamp to recorder (ms)")
    ax.set_ylabel("share of messages")
    ax.set_title("latency CDF per robot-state link")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    fig.savefig(out / "latency_cdf.png", dpi=120)
    plt.close(fig)
    written.append(out / "latency_cdf.png")
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for rid in _followers(log):
        s = log.robots[rid]
        age, used = leader_age_ms(s)
        order = np.argsort(s.sim_time_s[used], kind="stable")
        ax.plot(s.sim_time_s[used][order], age[used][order], label=rid, linewidth=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("age of the leader state used (ms)")
    ax.set_title("information age at each control step")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.savefig(out / "leader_age.png", dpi=120)
    plt.close(fig)
    written.append(out / "leader_age.png")
    return written
