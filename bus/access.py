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
fleet's status; an operator may only ask the supervisor. The live view for Foxglove has
an identity of its own that may only subscribe, like the recorder: to operate from
Foxglove it needs the operator's. Everything else is denied.

The configs are written into a folder created new for the run (mode 0700, files 0600,
never through a link), since whoever reads them holds the run's identities. Without TLS
the passwords cross the link in clear: fine on loopback, not across a network.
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

from bus.keys import ROOT
from robots.errors import FormationError

__all__ = [
    "ROUTER_CONFIG",
    "AccessError",
    "FleetIdentities",
    "SecureFolder",
    "access_control",
    "write_secure_configs",
]

ROUTER_CONFIG = "router"
"""The name of the router's config in a secure folder (``router.json5``)."""

PASSWORDS_FILE = "passwords.txt"
"""The router's dictionary of ``user:password`` lines, in the secure folder."""

_MEMBER_MESSAGES = ["declare_subscriber", "liveliness_token", "declare_liveliness_subscriber",
                    "liveliness_query"]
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
    secret: str = field(default_factory=lambda: secrets.token_hex(32), repr=False)

    @classmethod
    def generate(cls, robot_ids: list[str], nonce: str | None = None) -> FleetIdentities:
        """Fresh ids for one run; the same ``nonce`` gives the same ids. The passwords are
        always fresh: no nonce reproduces them."""
        seed = nonce if nonce is not None else secrets.token_hex(16)

        def zid(name: str) -> str:
            # A leading non-zero digit keeps the id's canonical hex form unchanged.
            return "a" + hashlib.sha256(f"{seed}/{name}".encode()).hexdigest()[:31]

        return cls(zid("supervisor"), zid("recorder"), zid("launcher"), zid("operator"),
                   {r: zid(f"robot/{r}") for r in robot_ids}, view=zid("view"))

    def by_process(self) -> dict[str, str]:
        """Process name (``supervisor``, ``recorder``, ``launcher``, ``operator``,
        ``view``, ``robot-<id>``) to its zenoh id."""
        out = {"supervisor": self.supervisor, "recorder": self.recorder,
               "launcher": self.launcher, "operator": self.operator}
        if self.view:
            out["view"] = self.view
        out.update({f"robot-{r}": z for r, z in self.robots.items()})
        return out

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


def access_control(fleet: str, ids: FleetIdentities) -> dict[str, Any]:
    """The router's ``access_control`` block for ``fleet``."""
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
    ]
    subjects = [_subject(name, getattr(ids, name))
                for name in ("supervisor", "recorder", "launcher", "operator")]
    if ids.view:
        subjects.append(_subject("view", ids.view))
    policies = [
        {"rules": ["member", "deliver", "supervisor-says", "supervisor-answers"],
         "subjects": ["supervisor"]},
        {"rules": ["member", "deliver"],
         "subjects": ["recorder", *(["view"] if ids.view else [])]},
        {"rules": ["member", "deliver", "launcher-asks"], "subjects": ["launcher"]},
        {"rules": ["deliver", "operator-asks"], "subjects": ["operator"]},
    ]
    for robot_id, zid in ids.robots.items():
        rules.append(_rule(f"robot-{robot_id}-says", ["ingress"], ["put"],
                           [f"{base}/robot/{robot_id}/state"]))
        rules.append(_rule(f"robot-{robot_id}-asks", ["ingress"], ["query"],
                           [f"{base}/clock/start", f"{base}/supervisor/resume/{robot_id}"]))
        subjects.append(_subject(f"robot-{robot_id}", zid))
        policies.append({"rules": ["member", "deliver", f"robot-{robot_id}-says",
                                   f"robot-{robot_id}-asks"],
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
