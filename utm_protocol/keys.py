"""Zenoh key expressions of the UTM bus (DESIGN.md, "Zenoh").

  utm/vehicle/<id>/state     a vehicle's state, every control step (messages.State)
  utm/vehicle/<id>/mission   the local waypoints of the mission a vehicle accepted (messages.Mission)
  utm/obstacle/<id>/state    a dynamic obstacle's state (messages.State)
  utm/wind/forecast          queryable: the wind field in force (messages.Forecast)
  utm/alive/<kind>/<id>      liveliness tokens of vehicles and obstacles
"""

from __future__ import annotations

KINDS = ("vehicle", "obstacle")
STATE_SUBSCRIPTIONS = ("utm/vehicle/*/state", "utm/obstacle/*/state")
MISSION_SUBSCRIPTION = "utm/vehicle/*/mission"
WIND_FORECAST = "utm/wind/forecast"
ALIVE_SUBSCRIPTION = "utm/alive/**"


def state_key(kind: str, ident: int) -> str:
    return f"utm/{kind}/{ident}/state"


def mission_key(ident: int) -> str:
    return f"utm/vehicle/{ident}/mission"


def alive_key(kind: str, ident: int) -> str:
    return f"utm/alive/{kind}/{ident}"


def parse_alive_key(key: str) -> tuple[str, int] | None:
    """(kind, id) of a liveliness token's key, or None for a key outside the contract."""
    parts = key.split("/")
    if len(parts) != 4 or parts[:2] != ["utm", "alive"] or parts[2] not in KINDS or not parts[3].isdigit():
        return None
    return parts[2], int(parts[3])
