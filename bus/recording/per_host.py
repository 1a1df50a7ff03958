"""A recorder per host (``record = "per-host"``): which host's recorder keeps which
message, and the names of their files and processes.

A host's own traffic is what its own processes put on the fleet's keys. By key: the
states of a robot (``robot/<id>/state``) are its host's, and everything else of the fleet
(commands, clock, scenario, replies; a key of no robot of the scenario, a stranger's, a
key off the contract) is the supervisor's host's. Every message put on the fleet's keys
is thus exactly one host's, so the files of all hosts together hold each once (a message
its sender put twice, as a lockstep robot does after a loss, is held twice, as one
recorder would).

A host without the supervisor subscribes to its own robots' state keys only; the
supervisor's host subscribes to the whole fleet and drops, before anything is queued or
decoded, the states of the other hosts' robots (zenoh has no "all but" key expression).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bus.keys import fleet_pattern, parse_key, state_key
from robots.scenario import Scenario

__all__ = ["RECORDER_NAME", "OwnTraffic", "host_recording_path", "recorder_name",
           "recorder_names", "recording_paths"]

RECORDER_NAME = "recorder"
"""The name (liveliness token, process) of the one recorder of a run."""
_CACHE_TOPICS = 4096
"""Topics whose owner is remembered (a fleet's own keys); others are parsed each time."""


def recorder_name(host: str | None) -> str:
    """``recorder`` for the one recorder of a run, ``recorder-<host>`` for a host's own."""
    return RECORDER_NAME if host is None else f"{RECORDER_NAME}-{host}"


def recorder_names(scenario: Scenario) -> list[str]:
    """The names of every recorder a run of ``scenario`` has."""
    if scenario.record == "per-host":
        return [recorder_name(h) for h in scenario.host_names()]
    return [RECORDER_NAME]


def host_recording_path(path: Path, host: str) -> Path:
    """The file of ``host``'s recorder for a run recorded to ``path``: ``run.mcap`` gives
    ``run.<host>.mcap``."""
    return path.with_name(f"{path.stem}.{host}{path.suffix}")


def recording_paths(scenario: Scenario, path: Path) -> dict[str | None, Path]:
    """The recording of each recorder of a run recorded to ``path``, by host (None: the
    one recorder, writing ``path`` itself)."""
    if scenario.record == "per-host":
        return {h: host_recording_path(path, h) for h in scenario.host_names()}
    return {None: path}


@dataclass(frozen=True)
class OwnTraffic:
    """The messages of fleet ``fleet`` that ``host``'s recorder keeps: ``subscriptions``
    are the key expressions it subscribes to, ``keeps(topic)`` whether a sample that came
    on ``topic`` is its own."""

    fleet: str
    host: str
    supervisor_host: str
    robot_hosts: dict[str, str]
    """The host of every robot of the scenario, by id."""

    @classmethod
    def of(cls, scenario: Scenario, host: str, fleet: str) -> OwnTraffic:
        """``host``'s traffic in a run of ``scenario`` as fleet ``fleet``; raises
        ``ValueError`` naming a host the scenario does not have."""
        names = scenario.host_names()
        if host not in names:
            expected = ", ".join(names) if names else "none: the scenario has no [[hosts]]"
            raise ValueError(f"--host {host!r}: not a host of the scenario; expected one "
                             f"of {expected}")
        supervisor = scenario.effective_supervisor_host()
        assert supervisor is not None  # a scenario with hosts has one
        return cls(fleet, host, supervisor,
                   {r.id: scenario.host_of(r.id) or supervisor for r in scenario.robots})

    @property
    def records_supervisor(self) -> bool:
        """Whether this is the supervisor's host (whose recorder keeps everything but the
        other hosts' robots' states)."""
        return self.host == self.supervisor_host

    @property
    def own_robots(self) -> list[str]:
        return [rid for rid, h in self.robot_hosts.items() if h == self.host]

    def subscriptions(self) -> list[str]:
        """The key expressions to subscribe to (none for a host with neither the
        supervisor nor robots)."""
        if self.records_supervisor:
            return [fleet_pattern(self.fleet)]
        return [state_key(self.fleet, rid) for rid in self.own_robots]

    def owner(self, topic: str) -> str:
        """The host whose recorder keeps a message on ``topic``."""
        info = parse_key(topic)
        if info is not None and info.kind == "state" and info.name is not None:
            return self.robot_hosts.get(info.name, self.supervisor_host)
        return self.supervisor_host

    def keeper(self) -> _Keeper:
        """A ``keeps(topic)`` that remembers the owners of the topics it has seen."""
        return _Keeper(self)


class _Keeper:
    """``OwnTraffic.owner(topic) == host`` with the answers for up to ``_CACHE_TOPICS``
    topics remembered (it runs in the recorder's zenoh callback, once a sample)."""

    def __init__(self, traffic: OwnTraffic) -> None:
        self._traffic = traffic
        self._known: dict[str, bool] = {}

    def __call__(self, topic: str) -> bool:
        known = self._known.get(topic)
        if known is None:
            known = self._traffic.owner(topic) == self._traffic.host
            if len(self._known) < _CACHE_TOPICS:
                self._known[topic] = known
        return known
