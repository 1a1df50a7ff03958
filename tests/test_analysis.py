"""Tests for supervisor.offline.analysis: followers that never tracked are named."""

from __future__ import annotations

from robots.scenario import RobotConfig, Scenario
from supervisor.offline.analysis import starved_followers
from supervisor.offline.series import LoadedLog, RobotSeries


def _log(robots: dict[str, list[str]], scenario: Scenario | None = None) -> LoadedLog:
    series = {rid: RobotSeries(rid, f"t/{rid}", leader_id=None if rid == "leader" else "leader",
                               modes=modes) for rid, modes in robots.items()}
    return LoadedLog(robots=series, topics={}, commands=[], start=None, scenario=scenario,
                     fleet=None, message_count=0, invalid_messages=0, truncated=False,
                     problem=None)


def test_a_follower_that_never_tracked_is_starved_and_one_that_did_is_not() -> None:
    log = _log({"leader": ["leading"], "f1": ["waiting", "waiting"],
                "f2": ["waiting", "tracking", "holding"], "f3": ["holding"]})
    assert starved_followers(log) == ["f1", "f3"]


def test_a_follower_of_the_scenario_with_no_state_recorded_is_starved_too() -> None:
    scenario = Scenario(robots=[RobotConfig(id="leader"), RobotConfig(id="f1", leader="leader"),
                                RobotConfig(id="f2", leader="leader")])
    log = _log({"leader": ["leading"], "f1": ["tracking"]})
    assert starved_followers(log, scenario) == ["f2"]
