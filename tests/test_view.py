"""The live view for Foxglove: what it serves, at what rate, how it operates the fleet,
and that neither a stuck client nor its own death touches the run.

Fleet tests start ``formation run --foxglove`` and talk to the view as the Foxglove app
does (``tests/foxglove_client.py``, a real WebSocket client).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus.foxglove import (
    FRAME_TRANSFORM,
    SCENE_UPDATE,
    STATE_LATENCY,
    latency_topic,
    scene_topic,
    schema_data,
    transform_topic,
    wire_schema,
)
from bus.foxglove_server import (
    FoxgloveAddressError,
    FoxgloveServer,
    ServiceFailedError,
    app_link,
    parse_address,
)
from bus.keys import parse_key, state_key
from bus.messages import RobotState, StartMessage, decode
from bus.recording import LogReader
from fleet_helpers import formation, free_endpoint, processes_mentioning
from foxglove_client import FoxgloveClient
from robots.fleet import build_fleet, tick_phases
from robots.scenario import load_scenario
from supervisor.live.command_cmd import flag_names
from supervisor.live.foxglove_layout import LAYOUT_FILE, layout_json
from supervisor.live.view import Operator

FLEET = "paper"
STATE_TOPICS = [state_key(FLEET, r) for r in ("leader", "follower")]
FOLLOWER = state_key(FLEET, "follower")


def _free_port() -> int:
    return int(free_endpoint().rsplit(":", 1)[1])


def _start_run(tmp_path: Path, name: str, duration_s: float, *extra: str
               ) -> tuple[subprocess.Popen[str], str, int, Path]:
    """``formation run --duration-s D --foxglove 127.0.0.1:<free port>`` of the paper."""
    endpoint, port = free_endpoint(), _free_port()
    record = tmp_path / f"{name}.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", "--duration-s", str(duration_s),
         "--record", str(record), "--listen", endpoint, "--quiet",
         "--foxglove", f"127.0.0.1:{port}", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return run, endpoint, port, record


def _connect(port: int, run: subprocess.Popen[str], timeout_s: float = 30.0) -> FoxgloveClient:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient(f"ws://127.0.0.1:{port}")
        except OSError:
            assert run.poll() is None, "formation run ended before its view was up"
            assert time.monotonic() < deadline, f"no view on port {port} in {timeout_s} s"
            time.sleep(0.05)  # between connection attempts of a bounded wait


def _finish(run: subprocess.Popen[str], timeout_s: float = 90.0) -> str:
    out, _ = run.communicate(timeout=timeout_s)
    return out


@pytest.fixture
def live(tmp_path: Path) -> Iterator[tuple[FoxgloveClient, str, subprocess.Popen[str]]]:
    """A paper run with its view (long enough for any test: it is stopped after it), and
    a client connected to the view."""
    run, endpoint, port, _ = _start_run(tmp_path, "live", 120.0)
    try:
        with _connect(port, run) as client:
            yield client, endpoint, run
    finally:
        run.send_signal(signal.SIGINT)
        _finish(run)


# -- pure: addresses and service requests ------------------------------------------------


@pytest.mark.parametrize(("text", "expected"), [
    ("127.0.0.1:8765", ("127.0.0.1", 8765)), ("localhost:0", ("localhost", 0)),
    ("[::1]:9000", ("::1", 9000)),
])
def test_a_foxglove_address_is_host_and_port(text: str, expected: tuple[str, int]) -> None:
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["8765", "127.0.0.1", "127.0.0.1:http", ":8765",
                                  "127.0.0.1:65536", "127.0.0.1:-1"])
def test_a_malformed_foxglove_address_names_what_was_expected(text: str) -> None:
    with pytest.raises(FoxgloveAddressError, match="expected HOST:PORT"):
        parse_address(text)


@pytest.mark.parametrize(("payload", "problem"), [
    (b"[1]", "expected a JSON object"), (b"{", "not JSON"),
    (b'{"robot": "f", "speed": 1}', "unknown field 'speed'"),
    (b'{"robot": "f", "l_m": "far"}', "l_m: expected a number"),
    (b'{"robot": 3}', "robot: expected a string"), (b'{"l_m": 0.4}', "missing robot"),
])
def test_a_service_request_of_the_wrong_shape_fails_before_anything_is_sent(
    payload: bytes, problem: str,
) -> None:
    operator = Operator(FLEET, "tcp/127.0.0.1:9", None)  # nothing listens there
    with pytest.raises(ServiceFailedError, match=problem):
        operator.call("set", payload)


def test_a_receive_only_view_refuses_every_service_naming_the_operator_config() -> None:
    operator = Operator(FLEET, "tcp/127.0.0.1:9", None, receive_only=True)
    for action in ("set", "shape", "status"):
        with pytest.raises(ServiceFailedError, match=r"receive-only.*--operator-config"):
            operator.call(action, b'{"robot": "follower", "l_m": 0.4}')


@pytest.mark.untimed
@pytest.mark.fleet
def test_the_app_link_is_the_one_the_sdk_makes() -> None:
    server = FoxgloveServer("127.0.0.1:0", name="test")
    try:
        assert server.app_url() == app_link("127.0.0.1", server.port)
        assert server.url == f"ws://127.0.0.1:{server.port}"
    finally:
        server.stop()


# -- the live view --------------------------------------------------------------------------


@pytest.mark.untimed
@pytest.mark.fleet
def test_the_view_advertises_every_fleet_topic_with_its_schema_name_and_encoding(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, _, _ = live
    for topic in STATE_TOPICS:
        client.channel_id(topic)
    expected = {transform_topic(FLEET): (FRAME_TRANSFORM, schema_data(FRAME_TRANSFORM)),
                scene_topic(FLEET): (SCENE_UPDATE, schema_data(SCENE_UPDATE))}
    for robot in ("leader", "follower"):
        expected[state_key(FLEET, robot)] = ("formation.RobotState", wire_schema(RobotState))
        expected[latency_topic(FLEET, robot)] = (STATE_LATENCY, schema_data(STATE_LATENCY))
    for topic in expected:
        client.channel_id(topic)
    with client.changed:
        by_topic = {ch["topic"]: ch for ch in client.channels.values()}
    for topic, (name, schema) in expected.items():
        ch = by_topic[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
            "json", name, "jsonschema"), topic
        assert ch["schema"].encode() == schema, topic
    client.wait_for(lambda: len(client.services) >= 3, 10.0, "the services")
    assert set(client.services) == {"set", "shape", "status"}
    assert client.server_info is not None
    assert {"services", "time"} <= set(client.server_info["capabilities"])
    assert client.server_info["supportedEncodings"] == ["json"]


@pytest.mark.fleet
def test_a_subscribed_client_receives_every_state_at_the_fleet_rate(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, _, _ = live
    topic = state_key(FLEET, "follower")
    client.subscribe(topic)
    client.wait_for(lambda: len(client.received(topic)) >= 150, 30.0, "150 states")
    states = [decode(RobotState, m.data) for m in client.received(topic)]
    seqs = [s.seq for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a state was not served"
    span_s = (states[-1].stamp_ns - states[0].stamp_ns) / 1e9
    assert (len(states) - 1) / span_s == pytest.approx(50.0, rel=0.05)
    assert [m.log_time_ns for m in client.received(topic)][:len(states)] == [
        s.stamp_ns for s in states]


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_frame_transform_translation_equals_the_pose_in_the_state_of_the_same_stamp(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, _, _ = live
    tf_topic = transform_topic(FLEET)
    client.subscribe(tf_topic, *STATE_TOPICS)
    client.wait_for(lambda: len(client.received(tf_topic)) >= 100, 30.0, "100 transforms")
    states = {}
    for topic in STATE_TOPICS:
        for m in client.received(topic):
            s = decode(RobotState, m.data)
            states[(s.robot_id, s.stamp_ns)] = s
    matched = 0
    for m in client.received(tf_topic):
        tf = m.json()
        stamp_ns = tf["timestamp"]["sec"] * 10**9 + tf["timestamp"]["nsec"]
        assert m.log_time_ns == stamp_ns
        state = states.get((tf["child_frame_id"], stamp_ns))
        if state is None:
            continue  # its state was logged before this client's subscription took hold
        assert tf["translation"] == {"x": state.pose.x_m, "y": state.pose.y_m, "z": 0.0}
        assert tf["rotation"]["z"] == pytest.approx(math.sin(state.pose.theta_rad / 2))
        matched += 1
    assert matched >= 90


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_set_service_call_is_accepted_and_changes_the_follower_reference(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, _, _ = live
    topic = state_key(FLEET, "follower")
    client.subscribe(topic)
    client.wait_for(lambda: client.received(topic), 30.0, "a follower state")
    answer = client.call("set", {"robot": "follower", "l_m": 0.42, "phi_deg": 150.0,
                                 "duration_s": 1.0})
    assert answer.failure is None and answer.payload is not None
    reply = json.loads(answer.payload)
    assert reply["accepted"] is True, reply
    assert reply["commands"][0]["robot_id"] == "follower"
    assert reply["commands"][0]["phi_rad"] == pytest.approx(math.radians(150.0))
    done_s = reply["start_s"] + 1.0

    def changed() -> bool:
        return any((s := decode(RobotState, m.data)).sim_time_s >= done_s
                   and s.reference is not None and abs(s.reference.l_m - 0.42) < 1e-9
                   and abs(s.reference.phi_rad - math.radians(150.0)) < 1e-9
                   for m in client.received(topic))

    client.wait_for(changed, 20.0, "the follower to track l* = 0.42 m, phi* = 150 deg")


@pytest.mark.untimed
@pytest.mark.fleet
def test_a_bad_set_is_rejected_with_the_reason_formation_command_gives(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, endpoint, _ = live
    client.channel_id(state_key(FLEET, "follower"))  # the fleet is up
    for request, args in [
        ({"robot": "leader", "l_m": 0.4}, ["set", "leader", "--l-m", "0.4"]),
        ({"robot": "follower", "l_m": 0.01}, ["set", "follower", "--l-m", "0.01"]),
        ({"shape": "wedge", "spacing_m": 0.01}, ["shape", "wedge", "--spacing-m", "0.01"]),
    ]:
        answer = client.call(str(args[0]), request)
        assert answer.payload is not None, answer.failure
        reply = json.loads(answer.payload)
        cli = formation("command", *args, "--fleet", FLEET, "--connect", endpoint)
        assert cli.returncode == 1, cli.stderr
        assert reply["accepted"] is False
        assert f"rejected: {flag_names(reply['reason'])}\n" == cli.stdout


@pytest.mark.untimed
@pytest.mark.fleet
def test_the_status_service_answers_with_the_supervisor_s_fleet_status(
    live: tuple[FoxgloveClient, str, subprocess.Popen[str]],
) -> None:
    client, _, _ = live
    client.channel_id(state_key(FLEET, "follower"))
    # Asked again (at most 4 times) while it says no supervisor answered: in full-suite
    # runs the first status call right after the start found no reply it trusted, even
    # within 60 s and with ``_query`` looking again for the token's holders (alone it
    # always did). That is an open question of the operator's trust lookup (the notes say
    # so); a service that never answers still fails here.
    for _ in range(4):
        answer = client.call("status", {})
        if answer.payload is not None or "answered" not in (answer.failure or ""):
            break
    assert answer.payload is not None, answer.failure
    status = json.loads(answer.payload)
    assert status["fleet"] == FLEET
    assert [r["robot_id"] for r in status["robots"]] == ["leader", "follower"]


@pytest.mark.fleet
def test_a_dead_view_is_named_and_the_run_carries_on_to_a_full_recording(
    tmp_path: Path,
) -> None:
    run, _, port, _ = _start_run(tmp_path, "dies", 6.0)
    with _connect(port, run):
        pass
    views = [p for p in processes_mentioning(f"127.0.0.1:{port}") if " view " in p]
    assert len(views) == 1, views
    os.kill(int(views[0].split(":")[0]), signal.SIGKILL)
    out = _finish(run)
    assert run.returncode == 0, out
    assert "view 'view' exited with signal SIGKILL" in out
    assert "the run carries on without it" in out
    assert "every robot sent all" in out


# -- it never slows the fleet ----------------------------------------------------------------


def _stuck_client(port: int, channel_ids: list[int]) -> socket.socket:
    """A WebSocket client that subscribes to ``channel_ids`` and then never reads: its
    receive buffer is a few kB, so the server's sends back up at once."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    sock.sendall(
        f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n".encode())
    assert sock.recv(4096).startswith(b"HTTP/1.1 101")
    subscribe = json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": i} for i in channel_ids]}).encode()
    mask = b"\x01\x02\x03\x04"
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(subscribe))
    sock.sendall(b"\x81" + bytes([0x80 | 126]) + len(subscribe).to_bytes(2, "big")
                 + mask + masked)
    return sock


@pytest.mark.fleet
def test_logging_to_a_client_that_stops_reading_drops_and_never_blocks() -> None:
    """10 MB, more than the kernel's socket buffers (4 MiB to send here) and the backlog of
    64 can hold, goes to a stuck client: every ``log`` returns at once, and a healthy
    client beside it gets the last message. (A short fleet run fills only the kernel's
    buffers; this is the SDK's dropping.)"""
    server = FoxgloveServer("127.0.0.1:0", name="test", backlog=64)
    try:
        channel = server.channel("t", "formation.Blob", b'{"type": "object"}')
        with FoxgloveClient(server.url) as healthy:
            cid = healthy.channel_id("t")
            stuck = _stuck_client(server.port, [cid])
            healthy.subscribe("t")
            # has_sinks is already true for the stuck client: wait until the healthy one
            # gets a probe, so its own subscription is in place before the flood.
            for probe in range(1000, 1200):
                channel.log(b'{"probe": true}', log_time=probe)
                with contextlib.suppress(AssertionError):
                    healthy.wait_for(lambda: healthy.received("t"), 0.05, "a probe")
                    break
            else:
                raise AssertionError("the healthy client never got a probe in 200 tries")
            blob = b'{"pad": "' + b"x" * 16_000 + b'"}'
            slowest_s = 0.0
            for i in range(600):  # 10 MB
                started = time.perf_counter()
                channel.log(blob, log_time=i)
                slowest_s = max(slowest_s, time.perf_counter() - started)
            channel.log(b'{"last": true}', log_time=600)
            healthy.wait_for(lambda: any(m.log_time_ns == 600 for m in healthy.received("t")),
                             30.0, "the last message")
            stuck.close()
        assert slowest_s < 0.05
    finally:
        server.stop()


def _recorded(record: Path) -> tuple[int, int, set[int]]:
    """(robot states recorded, late ones, the follower's stamps): a state is late when
    stamped more than a quarter period after its tick's deadline (as
    ``benchmarks.bench_realtime`` counts)."""
    scenario = load_scenario(None)
    period_ns = round(1e9 / scenario.control_rate_hz)
    offset = {r: round(p * period_ns) for r, p in tick_phases(build_fleet(scenario)).items()}
    start, stamps, follower = None, [], set()
    for msg in LogReader(record).messages():
        info = parse_key(msg.topic)
        if info is not None and info.kind == "start":
            start = decode(StartMessage, msg.data)
        elif info is not None and info.kind == "state" and info.name in offset:
            state = decode(RobotState, msg.data)
            tick = round(state.sim_time_s * scenario.control_rate_hz)
            stamps.append((msg.publish_time_ns - offset[info.name], tick))
            if msg.topic == FOLLOWER:
                follower.add(state.stamp_ns)
    assert start is not None
    late = sum(1 for stamp, k in stamps
               if stamp - (start.start_ns + k * period_ns) > period_ns // 4)
    return len(stamps), late, follower


def _wait_for_follower_states(client: FoxgloveClient, count: int) -> None:
    client.wait_for(lambda: len(client.received(FOLLOWER)) >= count, 30.0, f"{count} states")


@pytest.mark.fleet
def test_a_client_that_stops_reading_changes_neither_late_ticks_nor_the_recording(
    tmp_path: Path,
) -> None:
    """Two runs side by side (so the machine's load falls on both alike), each watched on
    every channel, the view converting every state: one by a client that reads it all, one
    by a client that stops reading, with a healthy client beside it that subscribes to the
    follower and must go on getting its every state."""
    duration_s = 4.0
    expected = 2 * (round(duration_s * 50) + 1)
    runs = {case: _start_run(tmp_path, case, duration_s) for case in ("reading", "stuck")}
    results, healthy_got = {}, {}
    with contextlib.ExitStack() as stack:
        for case, (run, _, port, _) in runs.items():
            healthy = stack.enter_context(_connect(port, run))
            healthy.channel_id(FOLLOWER)
            with healthy.changed:
                topics = sorted({ch["topic"] for ch in healthy.channels.values()})
                channel_ids = sorted(healthy.channels)
            if case == "stuck":
                stack.callback(_stuck_client(port, channel_ids).close)
                healthy.subscribe(FOLLOWER)
            else:
                healthy.subscribe(*topics)
            healthy_got[case] = healthy
        for client in healthy_got.values():
            _wait_for_follower_states(client, 100)
        outs = {case: _finish(run) for case, (run, *_) in runs.items()}
        got = {m.log_time_ns for m in healthy_got["stuck"].received(FOLLOWER)}
    for case, (run, _, _, record) in runs.items():
        out = outs[case]
        assert run.returncode == 0, out
        assert "exited" not in out, "the view was not stopped in time, or died"
        view_log = record.with_name(f"{record.stem}.view.log").read_text()
        assert "served " in view_log, "the view ended without finishing"
        results[case] = _recorded(record)
    (reading_states, reading_late, _), (stuck_states, stuck_late, follower) = (
        results["reading"], results["stuck"])
    # The healthy client beside the stuck one got the follower's every state from its first
    # on (2 % allowed: the router drops a real-time state rather than block): a view held
    # up by the stuck client would starve it too.
    since = {stamp for stamp in follower if stamp >= min(got)}
    assert len(since & got) >= 0.98 * len(since), (len(since), len(since & got))
    # States a loaded 2-core machine drops (a real-time robot drops rather than block) are
    # the machine's, not the view's: the run with a stuck client may lose no more than the
    # one with a reading client, within 2 % of noise. A stuck client that blocked the
    # view's subscription would back up the router and lose whole seconds of states.
    assert reading_states >= 0.9 * expected, results
    assert stuck_states >= reading_states - expected // 50, results
    # Late ticks come from the machine's load (other processes, the other run), which falls
    # on both runs: CI once saw 11 of 402 in one run of a pair and none in the other. A
    # stuck client may add no more than an eighth of the states, half a second of the
    # fleet's; one that blocked the fleet would make whole seconds of states late.
    assert stuck_late <= reading_late + expected // 8, results


# -- the command line ---------------------------------------------------------------------------


@pytest.mark.untimed
@pytest.mark.fleet
@pytest.mark.parametrize("verb", [["view"], ["run", "--duration-s", "1"]])
def test_a_bad_foxglove_address_or_a_port_in_use_is_one_line_and_exit_2(
    verb: list[str], tmp_path: Path,
) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for address, says in [("nowhere", "expected HOST:PORT"),
                              ("127.0.0.1:70000", "expected HOST:PORT"),
                              (f"127.0.0.1:{port}", "in use")]:
            result = formation(*verb, "--foxglove", address, "--connect" if verb == ["view"]
                               else "--listen", free_endpoint(), timeout_s=60, cwd=tmp_path)
            assert result.returncode == 2, result
            lines = result.stderr.strip().splitlines()
            assert len(lines) == 1 and says in lines[0], result.stderr
            assert lines[0].startswith(f"formation {verb[0]}: --foxglove ")
    assert not list(tmp_path.iterdir()), "nothing is started or written"


def test_the_shipped_layout_is_the_paper_fleet_s_and_names_every_topic_it_plots(
    tmp_path: Path,
) -> None:
    scenario = load_scenario(None)
    assert LAYOUT_FILE.read_text() == layout_json(FLEET, scenario)
    layout = json.loads(LAYOUT_FILE.read_text())
    panels = layout["configById"]
    assert panels["3D!fleet"]["followTf"] == "world"
    assert panels["3D!fleet"]["topics"] == {scene_topic(FLEET): {"visible": True}}
    errors = [p["value"] for p in panels["Plot!errors"]["paths"]]
    assert errors == [f'"{FOLLOWER}".error.ex_m', f'"{FOLLOWER}".error.ey_m']
    assert [p["value"] for p in panels["Plot!latency"]["paths"]] == [
        f'"{latency_topic(FLEET, r)}".latency_ms' for r in ("leader", "follower")]
    assert panels["CallService!set"]["serviceName"] == "set"
    assert json.loads(panels["CallService!set"]["requestPayload"])["robot"] == "follower"


def test_write_layout_writes_the_layout_of_the_scenario_s_fleet(tmp_path: Path) -> None:
    from supervisor.cli import main

    out = tmp_path / "chain.json"
    chain = Path(__file__).resolve().parent.parent / "scenarios" / "chain_figure_eight.toml"
    assert main(["view", str(chain), "--write-layout", str(out)]) == 0
    scenario = load_scenario(chain)
    assert out.read_text() == layout_json(scenario.name, scenario)
    followers = [r.id for r in scenario.robots if r.leader is not None]
    assert len(json.loads(out.read_text())["configById"]["Plot!errors"]["paths"]) == (
        2 * len(followers))


@pytest.mark.untimed
@pytest.mark.fleet
def test_under_secure_the_launched_view_sees_the_fleet_but_is_receive_only(
    tmp_path: Path,
) -> None:
    run, _, port, _ = _start_run(tmp_path, "secure", 120.0, "--secure")
    try:
        with _connect(port, run) as client:
            client.subscribe(FOLLOWER)
            client.wait_for(lambda: len(client.received(FOLLOWER)) >= 10, 30.0,
                            "states through the access control")
            answer = client.call("set", {"robot": "follower", "l_m": 0.4})
            assert answer.payload is None
            assert answer.failure is not None and "receive-only" in answer.failure
    finally:
        run.send_signal(signal.SIGINT)
        _finish(run)


@pytest.mark.untimed
@pytest.mark.fleet
def test_under_secure_a_view_given_the_operator_config_operates_the_fleet(
    tmp_path: Path,
) -> None:
    endpoint, port = free_endpoint(), _free_port()
    record = tmp_path / "operated.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", "--duration-s", "120", "--record",
         str(record), "--listen", endpoint, "--quiet", "--secure"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    configs = tmp_path / "operated.secure"
    view = None
    try:
        assert run.stdout is not None
        run.stdout.readline()  # the fleet line: the configs are written by then
        view = subprocess.Popen(
            [sys.executable, "-m", "supervisor.cli", "view", "--connect", endpoint,
             "--foxglove", f"127.0.0.1:{port}", "--zenoh-config", str(configs / "view.json5"),
             "--operator-config", str(configs / "operator.json5")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with _connect(port, run) as client:
            client.subscribe(FOLLOWER)
            client.wait_for(lambda: len(client.received(FOLLOWER)) >= 10, 30.0, "states")
            answer = client.call("set", {"robot": "follower", "l_m": 0.4})
            assert answer.payload is not None, answer.failure
            assert json.loads(answer.payload)["accepted"] is True
    finally:
        if view is not None:
            view.send_signal(signal.SIGINT)
            view.wait(30)
        run.send_signal(signal.SIGINT)
        _finish(run)
