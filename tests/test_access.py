"""``bus.access``: credentials written only into a folder made new for the run, never
through a link, and a router that admits a process only with its password and matches
its access-control subject by user name and id together."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from bus.access import (
    PASSWORDS_FILE,
    AccessError,
    FleetIdentities,
    SecureFolder,
    access_control,
    write_secure_configs,
)
from bus.keys import (
    alive_key,
    alive_pattern,
    command_key,
    scenario_key,
    settle_key,
    start_key,
    state_key,
    status_key,
    tick_key,
)
from bus.session import insecure_endpoint_reason, settle
from fleet_helpers import credentialed_client, free_endpoint, refusal
from supervisor.cli import main

FLEET = "guarded"
COMMAND = b'{"the": "supervisor says"}'
FORGED = b'{"the": "stranger says"}'


def _configs(tmp_path: Path) -> tuple[FleetIdentities, dict[str, Path]]:
    ids = FleetIdentities.generate(["r1"])
    with SecureFolder(tmp_path / "run.secure") as folder:
        return ids, write_secure_configs(folder, FLEET, ids)


def test_the_folder_is_0700_and_every_file_0600_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        _, written = _configs(tmp_path)
    finally:
        os.umask(old)
    folder = tmp_path / "run.secure"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(folder.iterdir())
    assert {p.name for p in files} == {PASSWORDS_FILE, *(p.name for p in written.values())}
    assert all(stat.S_IMODE(p.lstat().st_mode) == 0o600 for p in files)


def test_an_existing_folder_is_refused_and_left_as_it_was(tmp_path: Path) -> None:
    folder = tmp_path / "run.secure"
    folder.mkdir()
    (folder / "router.json5").write_text("{}")
    with pytest.raises(AccessError, match="already exists"):
        SecureFolder(folder)
    assert [p.name for p in folder.iterdir()] == ["router.json5"]
    assert (folder / "router.json5").read_text() == "{}"


def test_a_symlink_in_place_of_the_folder_is_refused_not_followed(tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "run.secure").symlink_to(elsewhere)
    with pytest.raises(AccessError, match="already exists"):
        SecureFolder(tmp_path / "run.secure")
    (tmp_path / "dangling.secure").symlink_to(tmp_path / "nowhere")
    with pytest.raises(AccessError, match="already exists"):
        SecureFolder(tmp_path / "dangling.secure")
    assert list(elsewhere.iterdir()) == [] and not (tmp_path / "nowhere").exists()


def test_a_symlink_planted_in_the_folder_is_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("original\n")
    ids = FleetIdentities.generate(["r1"])
    with SecureFolder(tmp_path / "run.secure") as folder:
        (folder.path / "router.json5").symlink_to(victim)
        with pytest.raises(AccessError, match=r"router\.json5: refused to write"):
            write_secure_configs(folder, FLEET, ids)
        folder.remove()
    assert victim.read_text() == "original\n"
    # remove() took away what it wrote and left what it did not: the planted link.
    assert [p.name for p in (tmp_path / "run.secure").iterdir()] == ["router.json5"]


def test_remove_takes_the_files_and_the_folder_away(tmp_path: Path) -> None:
    ids = FleetIdentities.generate(["r1"])
    with SecureFolder(tmp_path / "run.secure") as folder:
        write_secure_configs(folder, FLEET, ids)
        folder.remove()
    assert not (tmp_path / "run.secure").exists()


def test_each_client_holds_its_own_password_and_the_router_all_of_them(tmp_path: Path) -> None:
    ids, written = _configs(tmp_path)
    dictionary = (tmp_path / "run.secure" / PASSWORDS_FILE).read_text().splitlines()
    names = ids.by_process()
    assert sorted(dictionary) == sorted(f"{n}:{ids.password(n)}" for n in names)
    router = json.loads(written["router"].read_text())
    # The router holds the dictionary's path, no password of its own.
    assert router["transport"]["auth"]["usrpwd"] == {
        "dictionary_file": str((tmp_path / "run.secure" / PASSWORDS_FILE).absolute())}
    for name, zid in names.items():
        own = json.loads(written[name].read_text())
        assert own["id"] == zid
        assert own["transport"]["auth"]["usrpwd"] == {"user": name,
                                                      "password": ids.password(name)}
    # Fresh per run: the same nonce gives the same ids, never the same passwords.
    again = FleetIdentities.generate(["r1"], nonce="n")
    assert again.by_process() == FleetIdentities.generate(["r1"], nonce="n").by_process()
    assert again.password("operator") != FleetIdentities.generate(
        ["r1"], nonce="n").password("operator")
    assert again.secret not in repr(again)


def test_every_subject_matches_the_user_name_and_the_id_together() -> None:
    ids = FleetIdentities.generate(["r1", "router"])
    subjects = access_control(FLEET, ids)["subjects"]
    assert {s["id"]: (s["usernames"], s["zids"]) for s in subjects} == {
        name: ([name], [zid]) for name, zid in ids.by_process().items()}


@pytest.mark.parametrize(("endpoint", "tls", "refused"), [
    ("tcp/127.0.0.1:7447", False, False), ("tcp/127.3.4.5:7447", False, False),
    ("tcp/[::1]:7447", False, False), ("tcp/localhost:7447", False, False),
    ("tcp/0.0.0.0:7447", False, True), ("tcp/192.0.2.1:7447", False, True),
    ("tcp/[::]:7447", False, True), ("udp/10.0.0.1:7447", False, True),
    ("tls/192.0.2.1:7447", True, False), ("tls/127.0.0.1:7447", False, True),
])
def test_passwords_are_sent_only_over_loopback_or_tls(endpoint: str, tls: bool,
                                                      refused: bool) -> None:
    assert (insecure_endpoint_reason(endpoint, tls=tls) is not None) is refused


def test_secure_on_a_network_endpoint_without_tls_is_refused_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    code = main(["run", "--secure", "--record", str(tmp_path / "a.mcap"),
                 "--listen", "tcp/192.0.2.1:7447"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "in clear" in err, err
    assert not (tmp_path / "a.secure").exists()


def test_secure_refuses_a_secure_folder_left_from_before(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    (tmp_path / "a.secure").mkdir()
    code = main(["run", "--secure", "--record", str(tmp_path / "a.mcap"),
                 "--listen", free_endpoint()])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "a.secure: already exists" in err, err
    assert list((tmp_path / "a.secure").iterdir()) == []


@pytest.fixture
def secure_router(tmp_path: Path) -> Iterator[tuple[str, FleetIdentities, dict[str, Path]]]:
    """A real router with the access control and passwords of a fleet of one robot."""
    ids, written = _configs(tmp_path)
    endpoint = free_endpoint()
    router = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "router", "--listen", endpoint,
         "--zenoh-config", str(written["router"])],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield endpoint, ids, written
    finally:
        router.terminate()
        router.wait(timeout=10)


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_copied_id_without_its_password_is_refused_and_with_another_password_ignored(
    secure_router: tuple[str, FleetIdentities, dict[str, Path]],
) -> None:
    endpoint, ids, written = secure_router
    received: list[bytes] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        received.append(sample.payload.to_bytes())
        if sample.payload.to_bytes() == COMMAND:
            arrived.set()

    # The recorder (its own config) connects once the router is up, and listens.
    with zenoh.open(credentialed_client(endpoint, written["recorder"])) as recorder:
        sub = recorder.declare_subscriber(f"formation/{FLEET}/**", on_sample)
        assert settle(recorder, settle_key(FLEET), timeout_s=10.0)
        # Before the real supervisor connects, a stranger presents its id: with no
        # password, or a wrong one, the router refuses the connection.
        for user, password in ((None, None), ("supervisor", "0" * 64)):
            why = refusal(credentialed_client(endpoint, zid=ids.supervisor, wait=False, user=user,
                                   password=password))
            assert why is not None and "Unable to connect" in why, (user, why)
        # With a robot's real password and the supervisor's id, it connects, but its
        # user name and id match no subject together: its command is dropped.
        forger_cfg = credentialed_client(endpoint, zid=ids.supervisor, wait=False, user="robot-r1",
                             password=ids.password("robot-r1"))
        with zenoh.open(forger_cfg) as forger:
            assert forger.info.routers_zid()
            forger.put(command_key(FLEET, "r1"), FORGED)
            settle(forger, settle_key(FLEET))
        # The real supervisor, with its own config, is admitted and heard.
        supervisor_cfg = credentialed_client(endpoint, written["supervisor"], wait=False)
        with zenoh.open(supervisor_cfg) as supervisor:
            supervisor.put(command_key(FLEET, "r1"), COMMAND)
            assert arrived.wait(10.0), "the supervisor's command never arrived"
        sub.undeclare()
    assert received == [COMMAND]


@pytest.mark.untimed
@pytest.mark.fleet
def test_only_the_supervisor_may_command_run_the_clock_or_publish_the_scenario(
    secure_router: tuple[str, FleetIdentities, dict[str, Path]],
) -> None:
    # The operator and a robot connect with their own, genuine credentials: authenticated,
    # but neither may put on the supervisor's keys.
    endpoint, _ids, written = secure_router
    supervisor_keys = [command_key(FLEET, "r1"), start_key(FLEET), tick_key(FLEET),
                       scenario_key(FLEET)]
    own_state = b'{"the": "robot r1 says"}'
    received: list[tuple[str, bytes]] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        received.append((str(sample.key_expr), sample.payload.to_bytes()))
        if sample.payload.to_bytes() == COMMAND:
            arrived.set()

    with zenoh.open(credentialed_client(endpoint, written["recorder"])) as recorder:
        sub = recorder.declare_subscriber(f"formation/{FLEET}/**", on_sample)
        assert settle(recorder, settle_key(FLEET), timeout_s=10.0)
        with zenoh.open(credentialed_client(endpoint, written["operator"])) as operator:
            for key in supervisor_keys:
                operator.put(key, FORGED)
            # A query travels behind the puts on the same link: a round trip through the
            # router after them (the operator may not ask about liveliness).
            list(operator.get(status_key(FLEET), timeout=2.0))
        with zenoh.open(credentialed_client(endpoint, written["robot-r1"])) as robot:
            for key in supervisor_keys:
                robot.put(key, FORGED)
            robot.put(state_key(FLEET, "r1"), own_state)  # its own key: delivered
            assert settle(robot, settle_key(FLEET), timeout_s=10.0)
        with zenoh.open(credentialed_client(endpoint, written["supervisor"])) as supervisor:
            supervisor.put(command_key(FLEET, "r1"), COMMAND)
            assert arrived.wait(10.0), "the supervisor's command never arrived"
        sub.undeclare()
    assert received == [(state_key(FLEET, "r1"), own_state), (command_key(FLEET, "r1"), COMMAND)]


@pytest.mark.untimed
@pytest.mark.fleet
def test_each_process_may_declare_only_its_own_liveliness_token(
    secure_router: tuple[str, FleetIdentities, dict[str, Path]],
) -> None:
    """A robot with its genuine credentials declares the supervisor's, the recorder's and
    another robot's tokens before its own: only its own arrives (a member that could keep
    a dead robot's token up, or hold the supervisor's, would be believed); the supervisor
    and the recorder declare theirs."""
    endpoint, _ids, written = secure_router
    seen: list[str] = []
    changed = threading.Condition()

    def on_token(sample: zenoh.Sample) -> None:
        with changed:
            if sample.kind == zenoh.SampleKind.PUT:
                seen.append(str(sample.key_expr))
            changed.notify_all()

    def wait_for(key: str) -> None:
        with changed:
            assert changed.wait_for(lambda: key in seen, timeout=10.0), (key, seen)

    own, foreign = alive_key(FLEET, "robot", "r1"), [
        alive_key(FLEET, "supervisor", "supervisor"), alive_key(FLEET, "recorder", "recorder"),
        alive_key(FLEET, "robot", "r2")]
    with zenoh.open(credentialed_client(endpoint, written["launcher"])) as launcher:
        sub = launcher.liveliness().declare_subscriber(alive_pattern(FLEET), on_token)
        with zenoh.open(credentialed_client(endpoint, written["robot-r1"])) as robot:
            tokens = [robot.liveliness().declare_token(key) for key in [*foreign, own]]
            # Declared on one link in that order: the others would have come before it.
            wait_for(own)
            for token in tokens:
                token.undeclare()
        assert seen == [own]
        for name in ("supervisor", "recorder"):
            with zenoh.open(credentialed_client(endpoint, written[name])) as process:
                token = process.liveliness().declare_token(alive_key(FLEET, name, name))
                wait_for(alive_key(FLEET, name, name))
                token.undeclare()
        sub.undeclare()
    assert seen == [own, *foreign[:2]]
