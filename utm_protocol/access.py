"""Who may say what on the UTM bus: zenoh access control (zenoh manual, "Access Control") from the roster.

Every secured session enforces the same rules on what reaches it from each peer, which it knows
by the common name of the peer's certificate (``utm_protocol.credentials``). Anything not allowed
is denied:

- any member may read: subscribe, query, watch liveliness, on ``utm/**``;
- a fleet may publish its vehicles' keys (``utm/vehicle/<id>/**`` and their liveliness tokens,
  only the UAV ids the roster gives it, or any when it gives none), the dynamic obstacles it
  runs (``utm/obstacle/**``), and announce and answer the wind forecast (``utm/wind/forecast``:
  the fleet stands for the weather service);
- the station may publish only under ``utm/station/**``;
- a router forwards what others said, so its peers take from it what they would take from them:
  a router enforces these same rules on its own peers.

What a session sends out is not restricted: every peer that can connect holds a certificate of
the fleet's CA.
"""

from __future__ import annotations

from utm_protocol import keys
from utm_protocol.credentials import Member

READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]
PUBLISH = ["put", "delete"]
EVERYTHING = READ + PUBLISH + ["declare_queryable", "reply", "liveliness_token"]
STATION_PREFIX = "utm/station/**"


def _rule(rule_id: str, messages: list[str], key_exprs: list[str], flows=("ingress",)) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": list(flows), "messages": messages, "key_exprs": key_exprs}


def _vehicle_keys(member: Member) -> tuple[list[str], list[str]]:
    ids = ["*"] if member.vehicles is None else [str(v) for v in member.vehicles]
    return [f"utm/vehicle/{i}/**" for i in ids], [f"utm/alive/vehicle/{i}" for i in ids]


def rules_for(member: Member) -> list[dict]:
    """The rules a peer with `member`'s certificate is held to."""
    tag = member.name
    rules = [_rule(f"{tag}: read", READ, ["utm/**"])]
    if member.role == "fleet":
        published, alive = _vehicle_keys(member)
        rules += [
            _rule(f"{tag}: its vehicles", PUBLISH, published + ["utm/obstacle/**"]),
            _rule(f"{tag}: its liveliness", ["liveliness_token"], alive + ["utm/alive/obstacle/**"]),
            _rule(f"{tag}: the wind forecast", PUBLISH + ["declare_queryable", "reply"], [keys.WIND_FORECAST]),
        ]
    elif member.role == "station":
        rules.append(_rule(f"{tag}: station keys", PUBLISH, [STATION_PREFIX]))
    else:  # a router: it enforces the rules on its own peers
        rules.append(_rule(f"{tag}: forwarded", EVERYTHING, ["**"]))
    return rules


def acl_config(members: tuple[Member, ...]) -> dict:
    """The ``access_control`` section of a secured session's zenoh config."""
    rules = [_rule("out: to any member", EVERYTHING, ["**"], flows=("egress",))]
    subjects, policies = [], []
    for member in members:
        subject = f"subject {member.name}"
        subjects.append({"id": subject, "cert_common_names": [member.name]})
        mine = rules_for(member)
        rules += mine
        policies.append({"id": f"policy {member.name}", "subjects": [subject], "rules": ["out: to any member"] + [r["id"] for r in mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
