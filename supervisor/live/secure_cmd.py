"""``formation secure init``: the credentials of a fleet across hosts, written once, a
folder per host, for each host's launcher (``formation run --host NAME --secure-dir``)."""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

from bus.access import FleetIdentities, write_host_folders
from bus.session import tls_settings
from robots.errors import FormationError
from robots.scenario import load_scenario

__all__ = ["SecureInitError", "init_secure_folders"]


class SecureInitError(FormationError, ValueError):
    """A scenario ``formation secure init`` cannot write folders for."""


def init_secure_folders(scenario_path: Path, out_dir: Path, out: TextIO,
                        zenoh_config: Path | None = None) -> int:
    """Write ``out_dir/<host>/`` for every host of the scenario (``out_dir`` created new);
    ``zenoh_config`` gives TLS settings to merge into every file. Returns 0."""
    scenario = load_scenario(scenario_path)
    if not scenario.hosts:
        raise SecureInitError(f"{scenario_path}: no [[hosts]]; a fleet of one host needs no "
                              "folders written beforehand: formation run --secure")
    tls = tls_settings(zenoh_config) if zenoh_config is not None else {}
    ids = FleetIdentities.for_scenario(scenario)
    folders = write_host_folders(out_dir, scenario, ids,
                                 {"transport": {"link": {"tls": tls}}} if tls else None)
    for folder in folders.folders.values():
        folder.close()
    folders.root.close()
    print(f"wrote the credentials of fleet {scenario.name!r} in {out_dir}, a folder per host "
          f"({', '.join(folders.configs)}); copy each to its host, then on each: formation run "
          f"{scenario_path} --host NAME --secure-dir {out_dir}/NAME", file=out)
    return 0
