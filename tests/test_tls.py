"""Mutual TLS as README documents it: a whole fleet runs over it, and a client without a
certificate the fleet's CA signed, or one that does not trust the router's, is refused.

Certificates are made for the test with the ``openssl`` command line (skipped without it).
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import zenoh

from bus.keys import state_key
from bus.recording import LogReader
from bus.session import client_config
from fleet_helpers import formation, free_endpoint, processes_mentioning

pytestmark = [pytest.mark.fleet,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")]


def _openssl(*args: str | Path) -> None:
    subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True)


def _ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", d / f"{name}.key", "-out", d / f"{name}.pem", "-days", "2",
             "-subj", f"/CN={name}")


def _leaf(d: Path, name: str, ca: str) -> None:
    """A key and a certificate for 127.0.0.1, signed by ``ca``, good as server and client."""
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", d / f"{name}.key", "-out", d / f"{name}.csr", "-subj", f"/CN={name}")
    (d / f"{name}.ext").write_text(
        "subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", d / f"{name}.csr", "-CA", d / f"{ca}.pem",
             "-CAkey", d / f"{ca}.key", "-CAcreateserial", "-out", d / f"{name}.pem",
             "-days", "2", "-extfile", d / f"{name}.ext")


def _config(d: Path, name: str, **tls: str | bool) -> Path:
    """A zenoh config file with ``transport.link.tls`` set, the shape README gives."""
    path = d / f"{name}.json5"
    values = {k: str(d / v) if isinstance(v, str) else v for k, v in tls.items()}
    path.write_text(json.dumps({"transport": {"link": {"tls": values}}}), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet's CA with a router and a client certificate, and a stranger's CA with a
    client certificate of its own; config files for each kind of process."""
    d = tmp_path_factory.mktemp("pki")
    _ca(d, "ca")
    _ca(d, "stranger-ca")
    _leaf(d, "router", "ca")
    _leaf(d, "client", "ca")
    _leaf(d, "stranger", "stranger-ca")
    router = {"listen_certificate": "router.pem", "listen_private_key": "router.key"}
    client = {"connect_certificate": "client.pem", "connect_private_key": "client.key"}
    _config(d, "router", root_ca_certificate="ca.pem", enable_mtls=True, **router)
    _config(d, "client", root_ca_certificate="ca.pem", enable_mtls=True, **client)
    # One file for every process of `formation run`: each side takes the part it needs.
    _config(d, "fleet", root_ca_certificate="ca.pem", enable_mtls=True, **router, **client)
    _config(d, "no-certificate", root_ca_certificate="ca.pem")
    _config(d, "stranger", root_ca_certificate="ca.pem", enable_mtls=True,
            connect_certificate="stranger.pem", connect_private_key="stranger.key")
    _config(d, "distrusting", root_ca_certificate="stranger-ca.pem", enable_mtls=True, **client)
    # A router's lines but no CA: its clients cannot check the router, so none connects.
    _config(d, "untrusted-fleet", **router)
    return d


def test_a_fleet_runs_over_mutual_tls_and_records_every_state(pki: Path, tmp_path: Path) -> None:
    record = tmp_path / "tls.mcap"
    endpoint = free_endpoint("tls")
    result = formation("run", "--duration-s", "2", "--listen", endpoint, "--zenoh-config",
                       str(pki / "fleet.json5"), "--record", str(record), "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"router {endpoint}" in result.stdout
    assert "0 lost" in result.stdout
    states = Counter(m.topic for m in LogReader(record).messages()
                     if m.topic.endswith("/state"))
    # 2 s at 50 Hz, both ends included, for each robot.
    assert states == {state_key("paper", "leader"): 101, state_key("paper", "follower"): 101}


def test_a_secure_fleet_runs_over_mutual_tls_with_its_passwords_inside_it(
    pki: Path, tmp_path: Path,
) -> None:
    """``--secure`` with ``--zenoh-config`` takes the file's TLS settings into every
    process's config, so the passwords travel inside TLS."""
    record = tmp_path / "tls-secure.mcap"
    endpoint = free_endpoint("tls")
    result = formation("run", "--duration-s", "2", "--listen", endpoint, "--secure",
                       "--zenoh-config", str(pki / "fleet.json5"), "--record", str(record),
                       "--quiet")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 lost" in result.stdout
    states = Counter(m.topic for m in LogReader(record).messages()
                     if m.topic.endswith("/state"))
    assert states == {state_key("paper", "leader"): 101, state_key("paper", "follower"): 101}
    assert not (tmp_path / "tls-secure.secure").exists()  # the run's credentials went with it


@pytest.mark.untimed
def test_clients_the_fleet_did_not_certify_or_that_distrust_the_router_are_refused(
    pki: Path,
) -> None:
    endpoint = free_endpoint("tls")
    router = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "router", "--listen", endpoint,
         "--zenoh-config", str(pki / "router.json5")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def refusal(config: str) -> str | None:
            """Why a client with ``config`` cannot connect; None when it is connected."""
            try:
                session = zenoh.open(client_config(
                    endpoint, extra_config=pki / f"{config}.json5", wait_for_router=False))
            except zenoh.ZError as exc:
                return str(exc)
            with session:
                return None if len(session.info.routers_zid()) == 1 else "no router"

        # The fleet's own client connects, so the router is up and serving (bounded:
        # the router may still be starting; each refused try takes about two seconds).
        assert any(refusal("client") is None for _ in range(15))
        for config in ("no-certificate", "stranger", "distrusting"):
            why = refusal(config)
            # Refused at the handshake, not a config the client could not even read.
            assert why is not None and "Unable to connect" in why, (config, why)
        assert refusal("client") is None  # the refusals left the router working
    finally:
        router.terminate()
        router.wait(timeout=10)


def test_sigint_while_the_launcher_cannot_reach_its_router_stops_every_process(
    pki: Path, tmp_path: Path,
) -> None:
    endpoint = free_endpoint("tls")
    launcher = subprocess.Popen(
        [sys.executable, "-m", "supervisor.cli", "run", "--duration-s", "2", "--listen",
         endpoint, "--zenoh-config", str(pki / "untrusted-fleet.json5"), "--record",
         str(tmp_path / "never.mcap"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert launcher.stdout is not None
        for line in launcher.stdout:  # bounded: the launcher gives up by itself after 60 s
            if "waiting for the router at" in line:
                break
        launcher.send_signal(signal.SIGINT)
        out, _ = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 130, out
    assert "SIGINT: stopping the fleet" in out
    assert not processes_mentioning(endpoint)
