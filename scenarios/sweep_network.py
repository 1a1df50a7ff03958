"""Sweep network delay over scenarios/network_delay.toml and report what it costs.

For each delay (with and without leader-state prediction) this runs the real distributed
fleet, then ``formation analyze --against-ideal``, and prints per follower the median age
of the leader state used and the RMS difference from the ideal system; it also writes
sweep_network.png. Run from the repository: ``python scenarios/sweep_network.py``
(about 30 s per point with ``--duration-s 20``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from robots.scenario_toml import scenario_toml

HERE = Path(__file__).resolve().parent


def _toml(base: dict[str, Any], delay_ms: float, predict: bool) -> str:
    """``base`` with the network delay, leader prediction and a leader timeout that fits
    the delay, as a scenario file."""
    network = {**base["network"], "delay_ms": delay_ms}
    return scenario_toml({**base, "predict_leader": predict,
                          "leader_timeout_s": max(0.5, 3 * delay_ms / 1000), "network": network})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--delays-ms", default="0,25,50,100,200")
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--port", type=int, default=7461)
    args = parser.parse_args()
    base = tomllib.loads((HERE / "network_delay.toml").read_text())
    base["duration_s"] = args.duration_s
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for predict in (True, False):
            for delay in (float(d) for d in args.delays_ms.split(",")):
                scenario = Path(tmp) / "s.toml"
                scenario.write_text(_toml(base, delay, predict))
                record = Path(tmp) / f"d{delay:g}-{predict}.mcap"
                run = subprocess.run(
                    [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--record",
                     str(record), "--listen", f"tcp/127.0.0.1:{args.port}", "--quiet"],
                    capture_output=True, text=True)
                if run.returncode != 0:
                    print(run.stdout, run.stderr, file=sys.stderr)
                    return 1
                out = Path(tmp) / "a.json"
                subprocess.run([sys.executable, "-m", "supervisor.cli", "analyze", str(record),
                                "--against-ideal", "--json", str(out)], capture_output=True,
                               check=True)
                for f in json.loads(out.read_text())["followers"]:
                    rows.append((predict, delay, f["robot_id"], f["leader_age"]["age_ms_p50"],
                                 1000 * f["against_ideal"]["rms_difference_m"]))
                    print(f"predict={predict!s:<5} delay {delay:6.1f} ms  {f['robot_id']:<4} "
                          f"age p50 {rows[-1][3]:7.1f} ms  vs ideal rms {rows[-1][4]:7.3f} mm",
                          flush=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for predict in (True, False):
        for rid in sorted({r[2] for r in rows}):
            pts = [(r[1], r[4]) for r in rows if r[0] == predict and r[2] == rid]
            ax.plot(*zip(*pts, strict=True), "o-" if predict else "s--",
                    label=f"{rid}, {'predicted' if predict else 'as received'}")
    ax.set_xlabel("injected delay (ms)")
    ax.set_ylabel("RMS error vs ideal (mm)")
    ax.set_title("what network delay costs the formation")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    fig.savefig("sweep_network.png", dpi=120)
    print("wrote sweep_network.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
