"""The import floors of ARCHITECTURE.md hold (``tests/check_floors.py``), and the checker
itself catches what it is there to catch."""

from __future__ import annotations

import check_floors


def test_no_module_imports_a_higher_floor_or_closes_a_cycle() -> None:
    assert [str(v) for v in check_floors.check()] == []


def test_every_package_of_the_project_has_a_floor() -> None:
    known = check_floors.modules()
    packages = {check_floors.package_of(m, known) for m in known}
    assert packages == set(check_floors.FLOORS)


def test_the_checker_finds_a_cycle_in_a_graph_that_has_one() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert check_floors._cycles(graph) == [["a", "b", "c"]]
    assert check_floors._cycles({"a": {"b"}, "b": set()}) == []


def test_the_pure_modules_include_the_robot_math() -> None:
    known = check_floors.modules()
    for module in ("robots.plant", "robots.controller", "robots.decision",
                   "supervisor.live.shapes"):
        assert check_floors.is_pure(module, known), module
    assert not check_floors.is_pure("robots.node.process", known)
