"""Access control for a fleet: who may connect, and who may publish, query and answer on
which keys.

Every process of a ``--secure`` run authenticates to the router with a user name and a
password fresh for the run (zenoh's user/password authentication), and the router's
access-control subjects match the authenticated user name together with the process's
zenoh id: a client that presents another's id without its password is refused at the
handshake, and one with a password but another's id matches no subject. Only the
supervisor may publish formation commands, the clock and the scenario, and answer
queries; a robot may publish only its own state (and ask for the start and its own resume
information); the recorder may only subscribe, the launcher too, besides asking for the
fleet's status; an operator may only ask the supervisor. Each process may declare only
its own liveliness token. The live view for Foxglove has
an identity of its own that may only subscribe, like the recorder: to operate from
Foxglove it needs the operator's. Everything else is denied.

The configs are written into a folder created new for the run (mode 0700, files 0600,
never through a link), since whoever reads them holds the run's identities. Without TLS
the passwords cross the link in clear: fine on loopback, not across a network.

A fleet across ``[[hosts]]`` has a router per host, each with the same rules, and a
folder per host (``write_host_folders``) holding only what that host needs: its router's
config and dictionary, and the configs of its own processes. Routers authenticate like
clients: a router that connects to another host's router presents its own user name
(``router-<host>``) and password, which the other's dictionary admits and whose subject
may carry all of the fleet's traffic across the link; the connected-to router is known
to the one that dialled it by its zenoh id only (zenoh's user/password authentication
proves the opener's identity, not the listener's). With ``record = "per-host"`` each
host's recorder has an identity of its own (``recorder-<host>``) in its host's folder:
it may subscribe and declare its own liveliness token, nothing else. Each host's
launcher may also ask every router's admin space for its entry (``@/*/router``, across
the links too): how it counts the hosts it reaches, to tell its host cut off from the
supervisor gone.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.keys import ROOT, alive_key
from robots.errors import FormationError
from robots.scenario import Scenario

__all__ = [
    "ADMIN_ROUTERS",
    "HOST_MANIFEST",
    "ROUTER_CONFIG",
    "AccessError",
    "FleetIdentities",
    "HostFolders",
    "HostSide",
    "SecureFolder",
    "access_control",
    "host_sides",
    "read_host_folder",
    "write_host_folders",
    "write_secure_configs",
]

ROUTER_CONFIG = "router"
"""The name of the router's config in a secure folder (``router.json5``)."""

PASSWORDS_FILE = "passwords.txt"
"""The router's dictionary of ``user:password`` lines, in the secure folder."""

HOST_MANIFEST = "host.json"
"""In a host's folder: which fleet and host it is for (``{"fleet": ..., "host": ...}``)."""

SUPERVISOR_SIDE = ("supervisor", "operator", "view")
"""The processes that run beside the supervisor, on its host (and the one recorder of a
run recorded by one)."""

ADMIN_ROUTERS = "@/*/router"
"""Every reachable router's admin-space entry: what a host's launcher asks to count the
routers it reaches (``bus.session.router_config`` opens the admin space to reading)."""

_MEMBER_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
"""What every member of the fleet may do on its keys. A liveliness token is not among them:
each process may declare only its own (``alive_key``), so that no member can keep a dead
robot alive in the supervisor's eyes, or pose as the supervisor by its token."""
_DELIVERED = ["put", "delete", "query", "reply", "liveliness_token", "declare_subscriber",
              "declare_queryable", "declare_liveliness_subscriber", "liveliness_query"]


class AccessError(FormationError, OSError):
    """A secure folder or config that cannot be written safely."""


@dataclass(frozen=True)
class FleetIdentities:
    """The zenoh id of every process of a fleet (32 hex digits each), and the secret its
    passwords derive from. The user name of a process is its process name
    (``by_process``)."""

    supervisor: str
    recorder: str
    launcher: str
    operator: str
    robots: dict[str, str]
    view: str = ""
    """The live view's (``formation view``), receive-only; empty: no view."""
    routers: dict[str, str] = field(default_factory=dict)
    """Across ``[[hosts]]``: each host's router (user ``router-<host>``), by host name."""
    launchers: dict[str, str] = field(default_factory=dict)
    """Across ``[[hosts]]``: each host's launcher (user ``launcher-<host>``), by host."""
    recorders: dict[str, str] = field(default_factory=dict)
    """With ``record = "per-host"``: each host's recorder (user ``recorder-<host>``), by
    host."""
    secret: str = field(default_factory=lambda: secrets.token_hex(32), repr=False)

    @classmethod
    def generate(cls, robot_ids: list[str], nonce: str | None = None,
                 hosts: tuple[str, ...] = (), recorder_hosts: tuple[str, ...] = ()
                 ) -> FleetIdentities:
        """Fresh ids for one run (and a router and launcher for each of ``hosts``, a
        recorder for each of ``recorder_hosts``); the same ``nonce`` gives the same ids.
        The passwords are always fresh: no nonce reproduces them."""
        seed = nonce if nonce is not None else secrets.token_hex(16)

        def zid(name: str) -> str:
            # A leading non-zero digit keeps the id's canonical hex form unchanged.
            return "a" + hashlib.sha256(f"{seed}/{name}".encode()).hexdigest()[:31]

        return cls(zid("supervisor"), zid("recorder"), zid("launcher"), zid("operator"),
                   {r: zid(f"robot/{r}") for r in robot_ids}, view=zid("view"),
                   routers={h: zid(f"router/{h}") for h in hosts},
                   launchers={h: zid(f"launcher/{h}") for h in hosts},
                   recorders={h: zid(f"recorder/{h}") for h in recorder_hosts})

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> FleetIdentities:
        """Fresh ids for a run of ``scenario``: its robots, and across ``[[hosts]]`` a
        router and launcher per host and, recorded ``per-host``, a recorder per host."""
        hosts = tuple(scenario.host_names())
        return cls.generate([r.id for r in scenario.robots], hosts=hosts,
                            recorder_hosts=hosts if scenario.record == "per-host" else ())

    def by_process(self) -> dict[str, str]:
        """Process name (``supervisor``, ``recorder``, ``launcher``, ``operator``,
        ``view``, ``robot-<id>``) to its zenoh id."""
        out = {"supervisor": self.supervisor, "recorder": self.recorder,
               "launcher": self.launcher, "operator": self.operator}
        if self.view:
            out["view"] = self.view
        out.update({f"robot-{r}": z for r, z in self.robots.items()})
        return out

    def zid_of(self, user: str) -> str:
        """The zenoh id of ``user`` (a process name of ``by_process``, or
        ``router-<host>``, ``launcher-<host>`` or ``recorder-<host>`` across hosts)."""
        kind, _, host = user.partition("-")
        by_host = {"router": self.routers, "launcher": self.launchers,
                   "recorder": self.recorders}.get(kind, {})
        if host in by_host:
            return by_host[host]
        return self.by_process()[user]

    def password(self, process_name: str) -> str:
        """The password of ``process_name`` for this run (64 hex digits)."""
        return hmac.new(self.secret.encode(), process_name.encode(), hashlib.sha256).hexdigest()


def _rule(rule_id: str, flows: list[str], messages: list[str], keys: list[str]
          ) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys}


def _subject(process_name: str, zid: str) -> dict[str, Any]:
    # zenoh matches a subject when every attribute given matches: the authenticated user
    # name and the zenoh id together.
    return {"id": process_name, "usernames": [process_name], "zids": [zid]}


def access_control(fleet: str, ids: FleetIdentities,
                   links: dict[str, bool] | None = None) -> dict[str, Any]:
    """The router's ``access_control`` block for ``fleet``. Across hosts, ``links`` names
    the other hosts' routers linked to this one: True for one that connects here (known
    by its user name and id together, as a client is), False for one this router
    connects to (known by its id: it presents no password to the router that dials it).
    Every host's launcher and, recorded per host, every host's recorder has a subject of
    its own; a host's launcher (``launcher-<host>``, no other process) may ask the
    routers' admin space for their entries (``ADMIN_ROUTERS``), and a linked router
    carries that question and its answers."""
    base = f"{ROOT}/{fleet}"
    rules = [
        _rule("member", ["ingress"], _MEMBER_MESSAGES, [f"{base}/**"]),
        _rule("deliver", ["egress"], _DELIVERED, [f"{base}/**"]),
        _rule("supervisor-says", ["ingress"], ["put", "delete"],
              [f"{base}/robot/*/command", f"{base}/clock/**", f"{base}/scenario",
               f"{base}/supervisor/**"]),
        _rule("supervisor-answers", ["ingress"], ["declare_queryable", "reply"],
              [f"{base}/supervisor/**", f"{base}/clock/start"]),
        _rule("operator-asks", ["ingress"], ["query"],
              [f"{base}/supervisor/request", f"{base}/supervisor/status"]),
        _rule("launcher-asks", ["ingress"], ["query"], [f"{base}/supervisor/status"]),
        _rule("supervisor-token", ["ingress"], ["liveliness_token"],
              [alive_key(fleet, "supervisor", "supervisor")]),
        _rule("recorder-token", ["ingress"], ["liveliness_token"],
              [alive_key(fleet, "recorder", "recorder")]),  # per_host.RECORDER_NAME
    ]
    if ids.launchers:
        # How a host's launcher counts the routers it reaches (launcher._Watch).
        rules.append(_rule("launcher-counts-routers", ["ingress"], ["query"], [ADMIN_ROUTERS]))
        rules.append(_rule("routers-answer-launcher", ["egress"], ["reply"], [ADMIN_ROUTERS]))
    host_launcher_rules = ["member", "deliver", "launcher-asks", "launcher-counts-routers",
                           "routers-answer-launcher"]
    if links:
        # A linked router carries whatever the other host's router admitted from its own
        # clients (the same rules there), in both directions, and a launcher's question
        # to the routers' admin space with their answers.
        rules.append(_rule("router-link", ["ingress", "egress"], _DELIVERED, [f"{base}/**"]))
        rules.append(_rule("router-link-admin", ["ingress", "egress"], ["query", "reply"],
                           [ADMIN_ROUTERS]))
        # A router declares its admin space's queryable to the routers linked to it (a
        # key under ``@/<zid>/router``; measured: without this rule no question crosses).
        rules.append(_rule("router-link-admin-space", ["ingress", "egress"],
                           ["declare_queryable"], [f"{ADMIN_ROUTERS}/**"]))
    subjects = [_subject(name, getattr(ids, name))
                for name in ("supervisor", "recorder", "launcher", "operator")]
    if ids.view:
        subjects.append(_subject("view", ids.view))
    policies = [
        {"rules": ["member", "deliver", "supervisor-says", "supervisor-answers",
                   "supervisor-token"], "subjects": ["supervisor"]},
        {"rules": ["member", "deliver", "recorder-token"], "subjects": ["recorder"]},
        {"rules": ["member", "deliver", "launcher-asks"], "subjects": ["launcher"]},
        {"rules": ["deliver", "operator-asks"], "subjects": ["operator"]},
    ]
    if ids.view:
        policies.append({"rules": ["member", "deliver"], "subjects": ["view"]})
    for host, zid in ids.launchers.items():
        subjects.append(_subject(f"launcher-{host}", zid))
        policies.append({"rules": host_launcher_rules, "subjects": [f"launcher-{host}"]})
    if ids.recorders:
        # A host's recorder subscribes (and settles) but declares only its own token.
        rules.append(_rule("listens", ["ingress"], ["declare_subscriber", "liveliness_query"],
                           [f"{base}/**"]))
    for host, zid in ids.recorders.items():
        name = f"recorder-{host}"
        rules.append(_rule(f"{name}-token", ["ingress"], ["liveliness_token"],
                           [alive_key(fleet, "recorder", name)]))
        subjects.append(_subject(name, zid))
        policies.append({"rules": ["listens", "deliver", f"{name}-token"], "subjects": [name]})
    for host, dials_here in (links or {}).items():
        name = f"router-{host}"
        subjects.append(_subject(name, ids.routers[host]) if dials_here
                        else {"id": name, "zids": [ids.routers[host]]})
        policies.append({"rules": ["router-link", "router-link-admin", "router-link-admin-space"],
                         "subjects": [name]})
    for robot_id, zid in ids.robots.items():
        rules.append(_rule(f"robot-{robot_id}-says", ["ingress"], ["put"],
                           [f"{base}/robot/{robot_id}/state"]))
        rules.append(_rule(f"robot-{robot_id}-asks", ["ingress"], ["query"],
                           [f"{base}/clock/start", f"{base}/supervisor/resume/{robot_id}"]))
        rules.append(_rule(f"robot-{robot_id}-token", ["ingress"], ["liveliness_token"],
                           [alive_key(fleet, "robot", robot_id)]))
        subjects.append(_subject(f"robot-{robot_id}", zid))
        policies.append({"rules": ["member", "deliver", f"robot-{robot_id}-says",
                                   f"robot-{robot_id}-asks", f"robot-{robot_id}-token"],
                         "subjects": [f"robot-{robot_id}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


class SecureFolder:
    """A folder created new, mode 0700, whose files are created new, mode 0600, and never
    through a symbolic link. A context manager: leaving it closes the folder's descriptor
    (``remove`` takes the files away first)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            raise AccessError(
                f"{path}: already exists; a secure run writes its credentials only into a "
                "folder it creates new (remove it if it is left from an earlier run)"
            ) from None
        except OSError as exc:
            raise AccessError(f"{path}: cannot create the secure folder: {exc.strerror}"
                              ) from None
        try:
            self._fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
            os.fchmod(self._fd, 0o700)  # the umask may have taken bits, never added them
            info = os.fstat(self._fd)
        except OSError as exc:
            raise AccessError(f"{path}: cannot open the folder just created: {exc.strerror}"
                              ) from None
        if info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) != 0o700:
            os.close(self._fd)
            raise AccessError(f"{path}: not the folder just created (owner or mode changed)")
        self.written: list[str] = []

    def __enter__(self) -> SecureFolder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def write(self, name: str, text: str) -> Path:
        """Create ``name`` in the folder (mode 0600) with ``text``; refuses a name that
        exists, a symbolic link included, rather than write through it."""
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        try:
            fd = os.open(name, flags, 0o600, dir_fd=self._fd)
        except OSError as exc:
            raise AccessError(f"{self.path / name}: refused to write a credential file: "
                              f"{exc.strerror} (expected a name not yet in the folder)"
                              ) from None
        self.written.append(name)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), 0o600)
            f.write(text)
        return self.path / name

    def remove(self) -> None:
        """Remove the files this folder wrote, then the folder if nothing else is left."""
        for name in self.written:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(name, dir_fd=self._fd)
        self.written.clear()
        self.close()
        with contextlib.suppress(OSError):  # something it did not write: left for a person
            os.rmdir(self.path)


def _merged(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def write_secure_configs(folder: SecureFolder, fleet: str, ids: FleetIdentities,
                         extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """One zenoh config file per process in ``folder``, for ``--zenoh-config``: each
    client's holds its ``id`` and its user and password, the router's the access control
    and the dictionary of passwords. ``extra`` (e.g. TLS) is merged into every file."""
    extra = extra or {}
    names = ids.by_process()
    dictionary = folder.write(
        PASSWORDS_FILE, "".join(f"{name}:{ids.password(name)}\n" for name in names))
    router = _merged(extra, {
        "access_control": access_control(fleet, ids),
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary.absolute())}}},
    })
    written = {ROUTER_CONFIG: folder.write(f"{ROUTER_CONFIG}.json5", _json(router))}
    for name, zid in names.items():
        own = {"id": zid,
               "transport": {"auth": {"usrpwd": {"user": name,
                                                 "password": ids.password(name)}}}}
        written[name] = folder.write(f"{name}.json5", _json(_merged(extra, own)))
    return written


def _json(config: dict[str, Any]) -> str:
    return json.dumps(config, indent=2) + "\n"


@dataclass(frozen=True)
class HostSide:
    """One host of a fleet as its folder sees it: its robots, whether the supervisor (and
    operator, view) run there, the other hosts whose routers link to its own (``links``,
    as ``access_control`` takes them), and the user of the recorder beside its router."""

    name: str
    robots: tuple[str, ...]
    runs_supervisor: bool
    links: dict[str, bool]
    dialled_by: frozenset[str] = frozenset()
    """The hosts whose routers may connect to this one: their users are in its
    dictionary (a router both dials and is dialled by is known by id in ``links``)."""
    recorder: str | None = None
    """``recorder-<host>`` recorded per host, ``recorder`` on the supervisor's host of a
    run recorded by one; None: no recorder runs here."""


def _reached(endpoint: str) -> set[str]:
    """The forms a router's ``listen`` endpoint is dialled by on one machine."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    loopback = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host)
    return {endpoint} | ({f"{proto}/{loopback}:{port}"} if loopback else set())


def host_sides(scenario: Scenario) -> list[HostSide]:
    """Every host of ``scenario``'s ``[[hosts]]`` with the routers linked to its own.

    Host X dials host Y when one of X's ``connect`` endpoints is where Y listens; an
    endpoint that names no host's ``listen`` (another machine's address, as a deployment
    writes it) could be any other host's router, so X is taken to dial each of them (and
    each of them to know X by its password when X dials it)."""
    hosts = scenario.hosts
    dials: dict[str, set[str]] = {}
    for h in hosts:
        others = [o for o in hosts if o.name != h.name]
        dials[h.name] = set()
        for endpoint in h.connect:
            named = {o.name for o in others if endpoint in _reached(o.listen)}
            dials[h.name] |= named or {o.name for o in others}
    sup = scenario.effective_supervisor_host()
    sides = []
    for h in hosts:
        links = {o.name: False for o in hosts if o.name in dials[h.name]}
        links.update({o.name: True for o in hosts
                      if h.name in dials[o.name] and o.name not in links})
        recorder = (f"recorder-{h.name}" if scenario.record == "per-host"
                    else "recorder" if h.name == sup else None)
        sides.append(HostSide(h.name, tuple(scenario.robots_on(h.name)), h.name == sup,
                              links, frozenset(o.name for o in hosts if h.name in dials[o.name]),
                              recorder))
    return sides


def _host_processes(side: HostSide) -> dict[str, str]:
    """The client configs of ``side``'s folder: file name (without ``.json5``) to user (a
    file named after its user, but ``launcher.json5``)."""
    users = {"launcher": f"launcher-{side.name}"}
    if side.runs_supervisor:
        users.update({name: name for name in SUPERVISOR_SIDE})
    if side.recorder is not None:
        users[side.recorder] = side.recorder
    users.update({f"robot-{r}": f"robot-{r}" for r in side.robots})
    return users


def _write_host_folder(folder: SecureFolder, fleet: str, side: HostSide,
                       ids: FleetIdentities, extra: dict[str, Any]) -> dict[str, Path]:
    users = _host_processes(side)
    admitted = list(users.values())
    admitted += [f"router-{h}" for h in sorted(side.dialled_by)]
    folder.write(HOST_MANIFEST, json.dumps({"fleet": fleet, "host": side.name}) + "\n")
    folder.write(PASSWORDS_FILE, "".join(f"{u}:{ids.password(u)}\n" for u in admitted))
    name = f"router-{side.name}"
    usrpwd: dict[str, str] = {"dictionary_file": PASSWORDS_FILE}
    if any(not dials_here for dials_here in side.links.values()):
        usrpwd.update(user=name, password=ids.password(name))
    router = _merged(extra, {"id": ids.routers[side.name],
                             "access_control": access_control(fleet, ids, side.links),
                             "transport": {"auth": {"usrpwd": usrpwd}}})
    written = {name: folder.write(f"{ROUTER_CONFIG}.json5", _json(router))}
    for file_name, user in users.items():
        own = {"id": ids.zid_of(user), "transport": {"auth": {"usrpwd": {"user": user,
                                                           "password": ids.password(user)}}}}
        written[user] = folder.write(f"{file_name}.json5", _json(_merged(extra, own)))
    return written


def _has_identity(ids: FleetIdentities, user: str) -> bool:
    try:
        ids.zid_of(user)
    except KeyError:
        return False
    return True


class HostFolders:
    """A folder created new (as ``SecureFolder``) holding a folder per host of a fleet,
    each one ``SecureFolder`` too, written by ``write_host_folders``. ``configs[host]``
    maps each process's user name (``router-<host>``, ``launcher-<host>``,
    ``supervisor``, ``robot-<id>``, ...) to its config file in that host's folder."""

    def __init__(self, root: SecureFolder) -> None:
        self.root = root
        self.folders: dict[str, SecureFolder] = {}
        self.configs: dict[str, dict[str, Path]] = {}

    def remove(self) -> None:
        """Remove every host's folder, then the root (as ``SecureFolder.remove``)."""
        for folder in self.folders.values():
            folder.remove()
        self.root.remove()


def write_host_folders(root: Path, scenario: Scenario, ids: FleetIdentities,
                       extra: dict[str, Any] | None = None) -> HostFolders:
    """A folder per host of ``scenario``'s ``[[hosts]]`` under ``root`` (created new):
    ``root/<host>/`` holds ``host.json``, that host's router's ``router.json5`` and
    ``passwords.txt`` (its own processes and the routers that connect to it), and a
    config per process of the host (``launcher.json5``, ``robot-<id>.json5``; on the
    supervisor's host also ``supervisor``, ``operator``, ``view``; the recorder's,
    ``recorder.json5`` on the supervisor's host, or with ``record = "per-host"``
    ``recorder-<host>.json5`` on every host). ``ids`` needs a router and launcher for
    every host, and recorded per host a recorder for every host
    (``FleetIdentities.for_scenario``). ``extra`` (TLS) is merged into
    every file. Everything written is removed again if a write fails."""
    sides = host_sides(scenario)
    needed = [f"{kind}-{side.name}" for side in sides for kind in ("router", "launcher")]
    needed += [side.recorder for side in sides
               if side.recorder is not None and side.recorder != "recorder"]
    missing = [user for user in needed if not _has_identity(ids, user)]
    if missing:
        raise ValueError(f"no identity for {', '.join(missing)}; expected a router and "
                         "launcher per host, and a recorder per host recorded per host "
                         "(FleetIdentities.for_scenario)")
    folders = HostFolders(SecureFolder(root))
    try:
        for side in sides:
            folder = SecureFolder(root / side.name)
            folders.folders[side.name] = folder
            folders.configs[side.name] = _write_host_folder(folder, scenario.name, side, ids,
                                                            extra or {})
    except BaseException:
        folders.remove()
        raise
    return folders


def read_host_folder(path: Path, scenario: Scenario, host: str) -> dict[str, Path]:
    """The configs of ``host``'s folder written by ``write_host_folders`` (and copied to
    that host), by user name as ``HostFolders.configs`` has them. Raises ``AccessError``
    naming what is wrong: not a folder of its owner's alone, another fleet's or host's,
    a file missing."""
    try:
        info = path.lstat()
    except OSError as exc:
        raise AccessError(f"{path}: cannot read the host's secure folder: {exc.strerror}"
                          ) from None
    if not stat.S_ISDIR(info.st_mode):
        raise AccessError(f"{path}: not a folder (expected a host's folder written by "
                          "formation secure init)")
    if info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) & 0o077:
        raise AccessError(f"{path}: others may read it (mode {stat.S_IMODE(info.st_mode):o}); "
                          "a secure folder must be its owner's alone: chmod 700")
    try:
        manifest = json.loads((path / HOST_MANIFEST).read_text(encoding="utf-8"))
        fleet, its_host = str(manifest["fleet"]), str(manifest["host"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise AccessError(f"{path / HOST_MANIFEST}: unreadable ({exc}); expected a host's "
                          "folder written by formation secure init") from None
    if (fleet, its_host) != (scenario.name, host):
        raise AccessError(f"{path}: the folder of host {its_host!r} of fleet {fleet!r}; "
                          f"expected host {host!r} of fleet {scenario.name!r}")
    side = next(s for s in host_sides(scenario) if s.name == host)
    files = {f"router-{host}": f"{ROUTER_CONFIG}.json5"}
    files.update({user: f"{name}.json5" for name, user in _host_processes(side).items()})
    missing = [name for name in files.values() if not (path / name).is_file()]
    if missing:
        raise AccessError(f"{path}: missing {', '.join(sorted(missing))} (the scenario has "
                          "changed since formation secure init? write the folders again)")
    return {user: path / name for user, name in files.items()}
