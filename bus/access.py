"""Access control for a fleet: who may publish, query and answer on which keys.

The router enforces it with zenoh's access control, matching each connected process by
its zenoh id: only the supervisor may publish formation commands, the clock and the
scenario, and answer queries; a robot may publish only its own state (and ask for the
start and its own resume information); the recorder may only subscribe, the launcher
too, besides asking for the fleet's status; an operator may only ask the supervisor.
Everything else is denied, so a stranger on the network can neither command the fleet
nor spoof a robot. The live view for Foxglove has an identity of its own that may
only subscribe, like the recorder: to operate from Foxglove it needs the operator's.
"""

from __future__ import annotations

import hashlib
import json
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.keys import ROOT

__all__ = ["FleetIdentities", "access_control", "write_secure_configs"]

_MEMBER_MESSAGES = ["declare_subscriber", "liveliness_token", "declare_liveliness_subscriber",
                    "liveliness_query"]
_DELIVERED = ["put", "delete", "query", "reply", "liveliness_token", "declare_subscriber",
              "declare_queryable", "declare_liveliness_subscriber", "liveliness_query"]


@dataclass(frozen=True)
class FleetIdentities:
    """The zenoh id of every process of a fleet (32 hex digits each)."""

    supervisor: str
    recorder: str
    launcher: str
    operator: str
    robots: dict[str, str]
    view: str = ""
    """The live view's (``formation view``), receive-only; empty: no view."""

    @classmethod
    def generate(cls, robot_ids: list[str], nonce: str | None = None) -> FleetIdentities:
        """Fresh ids for one run; the same ``nonce`` gives the same ids."""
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


def _rule(rule_id: str, flows: list[str], messages: list[str], keys: list[str]
          ) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys}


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
    subjects = [
        {"id": "supervisor", "zids": [ids.supervisor]},
        {"id": "recorder", "zids": [ids.recorder]},
        {"id": "launcher", "zids": [ids.launcher]},
        {"id": "operator", "zids": [ids.operator]},
    ]
    if ids.view:
        subjects.append({"id": "view", "zids": [ids.view]})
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
        subjects.append({"id": f"robot-{robot_id}", "zids": [zid]})
        policies.append({"rules": ["member", "deliver", f"robot-{robot_id}-says",
                                   f"robot-{robot_id}-asks"],
                         "subjects": [f"robot-{robot_id}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def write_secure_configs(out_dir: Path, fleet: str, ids: FleetIdentities,
                         extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """One zenoh config file per process (its ``id``; the router's adds the access
    control), for ``--zenoh-config``. ``extra`` is merged into every file (e.g. TLS)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    router: dict[str, Any] = {**(extra or {}), "access_control": access_control(fleet, ids)}
    path = out_dir / "router.json5"
    path.write_text(json.dumps(router, indent=2) + "\n", encoding="utf-8")
    written["router"] = path
    for name, zid in ids.by_process().items():
        path = out_dir / f"{name}.json5"
        path.write_text(json.dumps({**(extra or {}), "id": zid}, indent=2) + "\n",
                        encoding="utf-8")
        written[name] = path
    return written
