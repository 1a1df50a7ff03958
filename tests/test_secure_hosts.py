"""``--secure`` across ``[[hosts]]``: a folder per host with only that host's credentials,
the routers admitting each other by password, and on the far host's router (the one
without the supervisor) a stranger can neither connect nor command nor spoof."""

from __future__ import annotations

import contextlib
import json
import os
import stat
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from bus.access import (
    AccessError,
    FleetIdentities,
    HostFolders,
    host_sides,
    read_host_folder,
    write_host_folders,
)
from bus.keys import (
    alive_key,
    alive_pattern,
    command_key,
    scenario_key,
    settle_key,
    start_key,
    state_key,
    tick_key,
)
from bus.messages import FormationCommand, Pose2D, RobotState, Twist2D, WheelSpeeds
from bus.session import router_config, settle
from fleet_helpers import credentialed_client, formation, free_endpoint, refusal, two_hosts_chain
from robots.scenario import load_scenario
from robots.simulation import simulate
from supervisor.cli import main
from supervisor.live.launcher import _Watch
from supervisor.offline.log_series import load_series

RUN_TIMEOUT_S = 120.0
"""Bound on one launcher's whole run (a 2 s lockstep run of two hosts takes about 4 s)."""

FORGED = b'{"the": "rogue says"}'
SECURE_RUN_S = 60.0
"""Sim time of the rehearsal a rogue attacks: lockstep runs 3 robots at about 1,700 ticks
a second here, so 3,000 ticks last long enough that most run after the rogue is connected
(it connects as the far host's router comes up, with the robots; a 2 s run was over
within 0.2 s of their start)."""


def _two_hosts(tmp_path: Path, record: str = "one") -> Path:
    """A chain leader (a) -> f1 (b) -> f2 (a); host b's router connects to host a's;
    recorded by ``record`` (``one`` or ``per-host``)."""
    path = tmp_path / "hosts.toml"
    path.write_text(two_hosts_chain(free_endpoint(), free_endpoint(), record=record),
                    encoding="utf-8")
    return path


def _dictionary(folder: Path) -> dict[str, str]:
    lines = (folder / "passwords.txt").read_text().splitlines()
    return dict(line.split(":", 1) for line in lines)


def _main(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_secure_init_writes_a_folder_per_host_with_only_that_hosts_credentials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    scenario = _two_hosts(tmp_path)
    out = tmp_path / "creds"
    code, stdout, _ = _main(capsys, "secure", "init", str(scenario), str(out))
    assert code == 0
    assert f"--host NAME --secure-dir {out}/NAME" in stdout
    a, b = out / "a", out / "b"
    assert sorted(p.name for p in out.iterdir()) == ["a", "b"]
    assert sorted(p.name for p in a.iterdir()) == sorted([
        "host.json", "passwords.txt", "router.json5", "launcher.json5", "supervisor.json5",
        "recorder.json5", "operator.json5", "view.json5", "robot-leader.json5",
        "robot-f2.json5"])
    assert sorted(p.name for p in b.iterdir()) == sorted([
        "host.json", "passwords.txt", "router.json5", "launcher.json5", "robot-f1.json5"])
    for path in (out, a, b, *a.iterdir(), *b.iterdir()):
        assert stat.S_IMODE(path.stat().st_mode) == (0o700 if path.is_dir() else 0o600), path
    assert json.loads((b / "host.json").read_text()) == {"fleet": "hosts", "host": "b"}
    # Each router admits its own host's processes, and a's also b's router (b dials a).
    pw_a, pw_b = _dictionary(a), _dictionary(b)
    assert sorted(pw_a) == sorted(["launcher-a", "supervisor", "recorder", "operator", "view",
                                   "robot-leader", "robot-f2", "router-b"])
    assert sorted(pw_b) == ["launcher-b", "robot-f1"]
    router_a = json.loads((a / "router.json5").read_text())
    router_b = json.loads((b / "router.json5").read_text())
    # b's router presents its password to a's; a's dials nobody and holds no password.
    assert router_b["transport"]["auth"]["usrpwd"] == {
        "dictionary_file": "passwords.txt", "user": "router-b", "password": pw_a["router-b"]}
    assert router_a["transport"]["auth"]["usrpwd"] == {"dictionary_file": "passwords.txt"}
    # The same rules on both routers; a knows b's router by name and id, b knows a's by id.
    acl_a, acl_b = router_a["access_control"], router_b["access_control"]
    assert acl_a["rules"] == acl_b["rules"] and acl_a["default_permission"] == "deny"
    subject = {s["id"]: s for s in acl_a["subjects"]}["router-b"]
    assert subject == {"id": "router-b", "usernames": ["router-b"], "zids": [router_b["id"]]}
    assert {s["id"]: s for s in acl_b["subjects"]}["router-a"] == {
        "id": "router-a", "zids": [router_a["id"]]}
    robot = json.loads((b / "robot-f1.json5").read_text())
    assert robot["transport"]["auth"]["usrpwd"] == {"user": "robot-f1",
                                                    "password": pw_b["robot-f1"]}
    # A folder that exists is never written into; a fleet of one host needs none.
    code, _, err = _main(capsys, "secure", "init", str(scenario), str(out))
    assert code == 2 and "already exists" in err
    one = tmp_path / "one.toml"
    one.write_text('name = "one"\n[[robots]]\nid = "leader"\n', encoding="utf-8")
    code, _, err = _main(capsys, "secure", "init", str(one), str(tmp_path / "x"))
    assert code == 2 and err.count("\n") == 1 and "no [[hosts]]" in err, err


@pytest.mark.parametrize(("hosts", "links", "dialled_by"), [
    # Rehearsal endpoints name each other: a chain c -> b -> a; a and c are not linked.
    ('[[hosts]]\nname = "a"\nlisten = "tcp/127.0.0.1:7447"\n'
     '[[hosts]]\nname = "b"\nlisten = "tcp/127.0.0.1:7448"\nconnect = ["tcp/127.0.0.1:7447"]\n'
     '[[hosts]]\nname = "c"\nlisten = "tcp/127.0.0.1:7449"\nconnect = ["tcp/127.0.0.1:7448"]\n',
     {"a": {"b": True}, "b": {"a": False, "c": True}, "c": {"b": False}},
     {"a": {"b"}, "b": {"c"}, "c": set()}),
    # A deployment's addresses name no listen endpoint: b may dial a or c, so it knows
    # both by id and both admit it by password; a wildcard listen is dialled on loopback,
    # and c's endpoint is where a and b both listen (one port, two machines): c knows
    # both by id (which also admits b's dial, its password checked at the handshake).
    ('[[hosts]]\nname = "a"\nlisten = "tcp/0.0.0.0:7447"\n'
     '[[hosts]]\nname = "b"\nlisten = "tcp/0.0.0.0:7447"\nconnect = ["tcp/host-a:7447"]\n'
     '[[hosts]]\nname = "c"\nlisten = "tcp/0.0.0.0:7448"\nconnect = ["tcp/127.0.0.1:7447"]\n',
     {"a": {"b": True, "c": True}, "b": {"a": False, "c": False},
      "c": {"a": False, "b": False}},
     {"a": {"b", "c"}, "b": {"c"}, "c": {"b"}}),
])
def test_each_router_admits_the_routers_that_dial_it_by_password_and_knows_those_it_dials_by_id(
    tmp_path: Path, hosts: str, links: dict[str, dict[str, bool]],
    dialled_by: dict[str, set[str]],
) -> None:
    path = tmp_path / "f.toml"
    path.write_text(f'name = "f"\n{hosts}[[robots]]\nid = "leader"\n', encoding="utf-8")
    sides = host_sides(load_scenario(path))
    assert {side.name: side.links for side in sides} == links
    # Every router that may dial a host is in that host's dictionary.
    assert {side.name: set(side.dialled_by) for side in sides} == dialled_by


def test_run_with_host_refuses_secure_without_the_hosts_shared_folder_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    scenario = _two_hosts(tmp_path)
    record = str(tmp_path / "r.mcap")
    code, _, err = _main(capsys, "run", str(scenario), "--host", "b", "--secure",
                         "--record", record)
    assert code == 2 and err.count("\n") == 1, err
    assert "formation secure init" in err and "--secure-dir OUTDIR/b" in err
    assert _main(capsys, "secure", "init", str(scenario), str(tmp_path / "creds"))[0] == 0
    code, _, err = _main(capsys, "run", str(scenario), "--host", "b", "--secure-dir",
                         str(tmp_path / "creds" / "a"), "--record", record)
    assert code == 2 and "the folder of host 'a'" in err, err
    (tmp_path / "creds" / "b").chmod(0o750)
    code, _, err = _main(capsys, "run", str(scenario), "--host", "b", "--secure-dir",
                         str(tmp_path / "creds" / "b"), "--record", record)
    assert code == 2 and "chmod 700" in err, err


def _ingress(acl: dict[str, Any], subject: str) -> set[tuple[str, str]]:
    """Every (message, key expression) ``subject``'s policies let into a router."""
    rules = {r["id"]: r for r in acl["rules"]}
    return {(message, key) for policy in acl["policies"] if subject in policy["subjects"]
            for rule in map(rules.__getitem__, policy["rules"]) if "ingress" in rule["flows"]
            for message in rule["messages"] for key in rule["key_exprs"]}


def test_secure_init_of_a_run_recorded_per_host_gives_each_hosts_recorder_its_own_identity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    scenario = _two_hosts(tmp_path, "per-host")
    out = tmp_path / "creds"
    assert _main(capsys, "secure", "init", str(scenario), str(out))[0] == 0
    a, b = out / "a", out / "b"
    # A recorder's config on every host, named after it; none for the one recorder,
    # which does not run.
    assert sorted(p.name for p in a.iterdir()) == sorted([
        "host.json", "passwords.txt", "router.json5", "launcher.json5", "supervisor.json5",
        "recorder-a.json5", "operator.json5", "view.json5", "robot-leader.json5",
        "robot-f2.json5"])
    assert sorted(p.name for p in b.iterdir()) == sorted([
        "host.json", "passwords.txt", "router.json5", "launcher.json5", "recorder-b.json5",
        "robot-f1.json5"])
    pw_a, pw_b = _dictionary(a), _dictionary(b)
    assert "recorder-a" in pw_a and not {"recorder", "recorder-b"} & set(pw_a)
    assert sorted(pw_b) == ["launcher-b", "recorder-b", "robot-f1"]
    recorder_b = json.loads((b / "recorder-b.json5").read_text())
    assert recorder_b["transport"]["auth"]["usrpwd"] == {"user": "recorder-b",
                                                         "password": pw_b["recorder-b"]}
    acl_a = json.loads((a / "router.json5").read_text())["access_control"]
    acl_b = json.loads((b / "router.json5").read_text())["access_control"]
    assert acl_a["rules"] == acl_b["rules"]
    subjects = {s["id"]: s for s in acl_b["subjects"]}
    assert subjects["recorder-b"] == {"id": "recorder-b", "usernames": ["recorder-b"],
                                      "zids": [recorder_b["id"]]}
    # A host's recorder subscribes and settles, and declares its own token only: it
    # never puts, asks or answers, nor poses as another process by its token.
    fleet = "formation/hosts"
    for acl in (acl_a, acl_b):
        for host in ("a", "b"):
            assert _ingress(acl, f"recorder-{host}") == {
                ("declare_subscriber", f"{fleet}/**"), ("liveliness_query", f"{fleet}/**"),
                ("liveliness_token", f"{fleet}/alive/recorder/recorder-{host}")}
    # Only the hosts' launchers may ask the routers' admin space (how a host counts the
    # routers it reaches), and the linked router carries the question.
    askers = {name: {s for s in {s["id"] for s in acl["subjects"]}
                     if ("query", "@/*/router") in _ingress(acl, s)}
              for name, acl in (("a", acl_a), ("b", acl_b))}
    assert askers == {"a": {"launcher-a", "launcher-b", "router-b"},
                      "b": {"launcher-a", "launcher-b", "router-a"}}


def test_a_host_folder_of_a_run_recorded_by_one_is_refused_once_the_file_records_per_host(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    assert _main(capsys, "secure", "init", str(_two_hosts(tmp_path)),
                 str(tmp_path / "creds"))[0] == 0
    per_host = load_scenario(_two_hosts(tmp_path, "per-host"))
    with pytest.raises(AccessError, match=r"missing recorder-b\.json5 \(the scenario has "
                                          "changed since formation secure init"):
        read_host_folder(tmp_path / "creds" / "b", per_host, "b")
    # Identities without the hosts' recorders cannot write a per-host run's folders.
    ids = FleetIdentities.generate([r.id for r in per_host.robots], hosts=("a", "b"))
    with pytest.raises(ValueError, match="no identity for recorder-a, recorder-b"):
        write_host_folders(tmp_path / "other", per_host, ids)
    assert not (tmp_path / "other").exists()


@dataclass
class _LinkedRouters:
    scenario: Path
    ids: FleetIdentities
    folders: HostFolders
    routers: dict[str, subprocess.Popen[bytes]]
    """Each host's router process, by host."""


@contextlib.contextmanager
def _linked_routers(tmp_path: Path, record: str) -> Iterator[_LinkedRouters]:
    """Host a's and host b's routers from their folders, b's connected to a's."""
    scenario = _two_hosts(tmp_path, record)
    loaded = load_scenario(scenario)
    ids = FleetIdentities.for_scenario(loaded)
    folders = write_host_folders(tmp_path / "creds", loaded, ids)
    routers = {}
    try:
        for host in loaded.hosts:
            links = [arg for c in host.connect for arg in ("--connect", c)]
            routers[host.name] = subprocess.Popen(
                [sys.executable, "-m", "supervisor.cli", "router", "--listen", host.listen,
                 *links, "--zenoh-config", str(folders.configs[host.name][f"router-{host.name}"])],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        yield _LinkedRouters(scenario, ids, folders, routers)
    finally:
        for router in routers.values():
            router.terminate()
            router.wait(timeout=10)


@pytest.fixture
def linked_routers(tmp_path: Path) -> Iterator[tuple[Path, FleetIdentities, HostFolders]]:
    """Host a's and host b's routers from their folders, b's connected to a's."""
    with _linked_routers(tmp_path, "one") as linked:
        yield linked.scenario, linked.ids, linked.folders


@pytest.mark.untimed
@pytest.mark.fleet
def test_on_the_far_hosts_router_strangers_cannot_connect_nor_link_and_a_robot_says_only_its_state(
    linked_routers: tuple[Path, FleetIdentities, HostFolders],
) -> None:
    scenario, ids, folders = linked_routers
    hosts = load_scenario(scenario).hosts
    near, far = hosts[0].listen, hosts[1].listen
    a, b = folders.configs["a"], folders.configs["b"]
    fleet = "hosts"
    heard: list[tuple[str, bytes]] = []
    command_heard: list[bytes] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        heard.append((str(sample.key_expr), sample.payload.to_bytes()))
        if str(sample.key_expr) == state_key(fleet, "f1"):
            arrived.set()

    # The recorder on host a listens to the whole fleet; robot f1 on host b, genuine.
    with zenoh.open(credentialed_client(near, a["recorder"])) as recorder, \
            zenoh.open(credentialed_client(far, b["robot-f1"])) as robot:
        sub = recorder.declare_subscriber(f"formation/{fleet}/**", on_sample)
        commands = robot.declare_subscriber(command_key(fleet, "f1"),
                                            lambda s: command_heard.append(s.payload.to_bytes()))
        # Strangers at b's router: no password, a wrong one, or the genuine password of a
        # process of host a (admitted by a's router only): refused at the handshake. Each
        # waits out its 2 s: they try side by side, and a stranger router tries to link
        # to a's router meanwhile.
        strangers = [(None, None), ("robot-f1", "0" * 64),
                     ("robot-leader", ids.password("robot-leader"))]
        with ThreadPoolExecutor(len(strangers)) as pool, \
                zenoh.open(router_config(free_endpoint(), connect=[near])) as stranger_router:
            refusals = list(pool.map(lambda up: refusal(credentialed_client(
                far, user=up[0], password=up[1], wait=False)), strangers))
            # It retried every 50 ms to 1 s for those 2 s: a handshake on loopback takes
            # milliseconds, so each refused attempt was one a genuine router would pass.
            assert not stranger_router.info.routers_zid(), "a stranger router linked to a's"
        for (user, _), why in zip(strangers, refusals, strict=True):
            assert why is not None and "Unable to connect" in why, (user, why)
        # The genuine robot may not command, run the clock, publish the scenario, nor say
        # another robot's state; its own state crosses both routers to host a.
        spoof = RobotState(
            robot_id="leader", seq=10**6, stamp_ns=time.time_ns(), sim_time_s=1e6,
            mode="leading", pose=Pose2D(x_m=5.0, y_m=5.0, theta_rad=1.0),
            twist=Twist2D(v_mps=0.0, omega_rad_s=0.0),
            wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0)).model_dump_json().encode()
        for key in (command_key(fleet, "f2"), start_key(fleet), tick_key(fleet),
                    scenario_key(fleet)):
            robot.put(key, FORGED)
        robot.put(state_key(fleet, "leader"), spoof)
        # Sent after the forged ones on the same link: once it is heard at host a, so
        # would they have been (zenoh keeps one publisher's order on one route).
        robot.put(state_key(fleet, "f1"), b"own state")
        assert arrived.wait(30.0), "robot f1's own state never crossed to host a"
        # The supervisor on host a commands f1 across the link.
        with zenoh.open(credentialed_client(near, a["supervisor"])) as supervisor:
            command = FormationCommand(seq=0, stamp_ns=time.time_ns(), robot_id="f1",
                                       start_s=0.0, duration_s=1.0, l_m=0.4, phi_rad=0.0)
            deadline = time.monotonic() + 30.0
            while not command_heard:  # b's router learns of f1's subscriber over the link
                assert time.monotonic() < deadline, "the supervisor's command never reached b"
                supervisor.put(command_key(fleet, "f1"), command.model_dump_json())
                settle(supervisor, settle_key(fleet), timeout_s=1.0)
        sub.undeclare()
        commands.undeclare()
    # The recorder heard f1's own state and the supervisor's commands, nothing forged.
    assert [h for h in heard if h[0] != command_key(fleet, "f1")] == [
        (state_key(fleet, "f1"), b"own state")]
    assert {h[1] for h in heard if h[0] == command_key(fleet, "f1")} == {
        command.model_dump_json().encode()}
    assert command_heard[0] == command.model_dump_json().encode()


ANSWER_TIMEOUT_S = 0.5
"""launcher.CUT_QUERY_TIMEOUT_S: how long a launcher waits for the routers' answers."""
LINK_TIMEOUT_S = 30.0
"""Bound on b's router linking to a's (it retries every 1 s at most; a loaded 2-core
machine starts two routers in a few seconds) and on the link's loss being seen once a's
router is stopped (its socket closes at once; the lease, 3 s, bounds it otherwise)."""


def _answering(watch: _Watch, expected: int) -> int:
    """The routers answering ``watch``'s launcher once ``expected`` do, or at
    ``LINK_TIMEOUT_S`` whatever the last look found."""
    deadline = time.monotonic() + LINK_TIMEOUT_S
    while (count := watch.routers_answering(ANSWER_TIMEOUT_S)) != expected:
        if time.monotonic() > deadline:
            break
    return count


@pytest.mark.untimed
@pytest.mark.fleet
def test_under_secure_a_hosts_launcher_counts_the_routers_it_reaches_and_a_recorder_only_its_token(
    tmp_path: Path,
) -> None:
    with _linked_routers(tmp_path, "per-host") as linked:
        hosts = load_scenario(linked.scenario).hosts
        near, far = hosts[0].listen, hosts[1].listen
        a, b = linked.folders.configs["a"], linked.folders.configs["b"]
        tokens: list[str] = []
        arrived = threading.Event()
        own = alive_key("hosts", "recorder", "recorder-b")

        def on_token(sample: zenoh.Sample) -> None:
            tokens.append(str(sample.key_expr))
            if str(sample.key_expr) == own:
                arrived.set()

        with zenoh.open(credentialed_client(far, b["launcher-b"])) as launcher, \
                _Watch(launcher, "hosts", progress=False) as watch, \
                zenoh.open(credentialed_client(near, a["supervisor"])) as supervisor, \
                zenoh.open(credentialed_client(far, b["recorder-b"])) as recorder, \
                zenoh.open(credentialed_client(far, b["robot-f1"])) as robot:
            # How the launcher of a host without the supervisor tells its host cut off
            # (fewer routers answer than the file has hosts) from the supervisor gone.
            assert _answering(watch, 2) == 2
            # The admin space stays closed to every other process, even its own router's.
            for other in (robot, recorder):
                assert not list(other.get("@/*/router", timeout=ANSWER_TIMEOUT_S))
            # Host b's recorder may declare its own token, never a robot's.
            with supervisor.liveliness().declare_subscriber(
                    alive_pattern("hosts"), on_token, history=True):
                forged = recorder.liveliness().declare_token(alive_key("hosts", "robot", "f1"))
                token = recorder.liveliness().declare_token(own)
                # Declared after the forged one, on the same link: once it is seen at
                # host a, so would the forged one have been.
                assert arrived.wait(LINK_TIMEOUT_S), "recorder-b's own token never reached a"
                token.undeclare()
                forged.undeclare()
            # The own token may come twice (the subscriber's history and the live PUT
            # can both carry it); the forged one must never come.
            assert set(tokens) == {own}, tokens
            # Host a's router stopped: b's launcher hears its own router alone.
            linked.routers["a"].terminate()
            linked.routers["a"].wait(timeout=10)
            assert _answering(watch, 1) == 1


def _assert_equals_the_sampled_simulation(scenario: Path, record: Path | list[Path],
                                          duration_s: float | None = None) -> None:
    log = load_series(record)
    trace = simulate(load_scenario(scenario), sampled=True, duration_s=duration_s)
    assert sorted(log.robots) == sorted(trace.robot_ids)
    for i, rid in enumerate(trace.robot_ids):
        series = log.robots[rid]
        # A robot done with its last tick may send its last states again (RELIABILITY.md).
        seqs, first = np.unique(series.seq, return_index=True)
        assert seqs.tolist() == list(range(len(trace.time_s))), rid
        assert np.abs(series.pose[first, :2] - trace.pose[:, i, :2]).max() <= 1e-9, rid


class _Rogue(threading.Thread):
    """While the run lasts: a stranger with the password of the far host's robot but an
    id of its own (authenticated, matching no subject) puts forged commands and states on
    the far host's router, and strangers without a right password try to connect."""

    def __init__(self, far: str, folder: Path, run: subprocess.Popen[str]) -> None:
        super().__init__(daemon=True)
        self.far, self.folder, self.run_ = far, folder, run
        self.puts = 0
        self.first_put_ns = self.last_put_ns = 0
        """Wall-clock instants of its first and last forgeries (as states are stamped)."""
        self.refusals: list[str | None] = []
        self.failure: BaseException | None = None

    def run(self) -> None:
        try:
            self._attack()
        except BaseException as exc:  # the test reports it
            self.failure = exc

    def _attack(self) -> None:
        config = self.folder / "robot-f1.json5"
        deadline = time.monotonic() + RUN_TIMEOUT_S
        auth = None
        while auth is None:  # written before any child starts (created, then filled)
            try:
                auth = json.loads(config.read_text())["transport"]["auth"]
            except (OSError, ValueError):
                if self.run_.poll() is not None or time.monotonic() > deadline:
                    return
                time.sleep(0.01)  # a bounded wait for the launcher to write the folder
        cfg = credentialed_client(self.far)  # waits for the router, as the run's own clients do
        cfg.insert_json5("id", json.dumps("bad0bad0bad0bad0bad0bad0bad0bad0"))
        cfg.insert_json5("transport/auth", json.dumps(auth))
        command = FormationCommand(seq=0, stamp_ns=time.time_ns(), robot_id="f2",
                                   start_s=0.0, duration_s=0.5, l_m=0.9, phi_rad=1.0)
        strangers = threading.Thread(target=self._strangers, daemon=True)
        with zenoh.open(cfg) as rogue:
            while self.run_.poll() is None:
                spoof = RobotState(
                    robot_id="leader", seq=self.puts, stamp_ns=time.time_ns(),
                    sim_time_s=0.0, mode="leading", pose=Pose2D(x_m=5.0, y_m=5.0, theta_rad=1.0),
                    twist=Twist2D(v_mps=1.0, omega_rad_s=0.0),
                    wheels=WheelSpeeds(left_rad_s=0.0, right_rad_s=0.0))
                rogue.put(command_key("hosts", "f2"), command.model_dump_json())
                rogue.put(state_key("hosts", "leader"), spoof.model_dump_json())
                self.last_put_ns = time.time_ns()
                self.first_put_ns = self.first_put_ns or self.last_put_ns
                self.puts += 1
                if self.puts == 10:  # the router is up: strangers without a password try
                    strangers.start()
                time.sleep(0.02)  # paced: forgeries all through the run, not a flood
        strangers.join(timeout=30)

    def _strangers(self) -> None:
        for user, password in ((None, None), ("robot-f1", "0" * 64)):
            self.refusals.append(refusal(credentialed_client(self.far, user=user, password=password,
                                                  wait=False)))


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_secure_rehearsal_of_two_hosts_holds_off_a_rogue_on_the_far_host_and_equals_simulate(
    tmp_path: Path,
) -> None:
    scenario = _two_hosts(tmp_path)
    far = load_scenario(scenario).hosts[1].listen
    record = tmp_path / "run.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--secure",
         "--lockstep", "--duration-s", str(SECURE_RUN_S), "--record", str(record), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rogue = _Rogue(far, tmp_path / "run.secure" / "b", run)
    rogue.start()
    try:
        out, _ = run.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    rogue.join(timeout=30)
    assert rogue.failure is None, rogue.failure
    assert run.returncode == 0, out
    assert "secure: the routers admit only this run's processes" in out
    assert len(rogue.refusals) == 2 and all(
        why is not None and "Unable to connect" in why for why in rogue.refusals), rogue.refusals
    # Forgeries went on over most of the run (the rogue connects as soon as b's router
    # is up, the robots start after it; a fresh clone's run once had 79 % of its states
    # after the first forgery, so "most" is a majority) to after its last state, and none
    # took: every pose is the sampled simulation's.
    stamps = np.concatenate([s.stamp_ns for s in load_series(record).robots.values()])
    assert rogue.last_put_ns > stamps.max()
    assert np.mean(stamps > rogue.first_put_ns) > 0.5, (rogue.first_put_ns, stamps.min())
    _assert_equals_the_sampled_simulation(scenario, record, duration_s=SECURE_RUN_S)
    assert not (tmp_path / "run.secure").exists()  # the run's credentials died with it


def _messages(path: Path) -> Counter[tuple[str, bytes]]:
    """(topic, payload) of every message, counted, by the official reader."""
    with path.open("rb") as f:
        return Counter((channel.topic, bytes(message.data)) for _, channel, message
                       in make_reader(f).iter_messages(log_time_order=False))


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_secure_rehearsal_recorded_per_host_writes_each_hosts_file_and_equals_simulate(
    capsys: pytest.CaptureFixture[str], tmp_path: Path,
) -> None:
    scenario = _two_hosts(tmp_path, "per-host")
    record = tmp_path / "run.mcap"
    done = formation("run", str(scenario), "--secure", "--lockstep", "--quiet",
                     "--record", str(record), timeout_s=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    file_a, file_b = tmp_path / "run.a.mcap", tmp_path / "run.b.mcap"
    assert f"recording per host: recorder-a {file_a}, recorder-b {file_b}" in done.stdout
    assert "secure: the routers admit only this run's processes" in done.stdout
    assert f"recordings: {file_a}, {file_b}" in done.stdout  # the summary read both
    assert not record.exists() and not (tmp_path / "run.secure").exists()
    # Each host's recorder, under its own identity, kept its own host's traffic.
    in_a, in_b = _messages(file_a), _messages(file_b)
    assert {topic for topic, _ in in_b} == {state_key("hosts", "f1")}
    assert state_key("hosts", "f1") not in {topic for topic, _ in in_a}
    merged = tmp_path / "merged.mcap"
    assert main(["merge", str(file_a), str(file_b), str(merged)]) == 0
    capsys.readouterr()
    assert _messages(merged) == in_a + in_b
    # The merge holds every robot's every state, each pose the sampled simulation's.
    _assert_equals_the_sampled_simulation(scenario, merged)


@pytest.mark.untimed
@pytest.mark.fleet
def test_one_launcher_per_host_shares_the_folders_of_secure_init_and_completes_the_run(
    tmp_path: Path,
) -> None:
    # Recorded per host, so host b's recorder runs from b's folder too.
    scenario = _two_hosts(tmp_path, "per-host")
    creds = tmp_path / "creds"
    assert formation("secure", "init", str(scenario), str(creds), timeout_s=30).returncode == 0
    os.rename(creds / "b", tmp_path / "copied-to-b")  # a host's folder works wherever it is
    launchers = []
    try:
        for host, folder in (("a", creds / "a"), ("b", tmp_path / "copied-to-b")):
            (tmp_path / host).mkdir()
            launchers.append(subprocess.Popen(
                [sys.executable, "-m", "supervisor.cli", "run", str(scenario), "--lockstep",
                 "--host", host, "--secure-dir", str(folder), "--quiet",
                 "--record", str(tmp_path / host / "run.mcap")],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        outs = [p.communicate(timeout=RUN_TIMEOUT_S)[0] for p in launchers]
    finally:
        for p in launchers:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [p.returncode for p in launchers] == [0, 0], outs
    file_a, file_b = tmp_path / "a" / "run.a.mcap", tmp_path / "b" / "run.b.mcap"
    assert "the summary is of host 'a''s own recording only" in outs[0]
    assert f"host 'b': its robots are done; its recording: {file_b}" in outs[1]
    _assert_equals_the_sampled_simulation(scenario, [file_a, file_b])
    assert sorted(p.name for p in (creds / "a").iterdir())  # the shared folder is kept
