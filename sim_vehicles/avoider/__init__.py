"""Onboard avoiders: each turns a vehicle's view of its surroundings into a control of eq. 2."""

from __future__ import annotations

from sim_vehicles.avoider.base import Avoider, Command, Neighbour, Observation
from sim_vehicles.avoider.safety import SafetyFilter
from sim_vehicles.avoider.straight import StraightAvoider

AVOIDERS = {
    "straight": StraightAvoider,
    "safe": lambda: SafetyFilter(StraightAvoider(), name="safe"),  # straight, with the safety filter
    "drl": lambda: __import__("sim_vehicles.avoider.drl", fromlist=["make_drl"]).make_drl(),  # learned policy + course + detour + filter
    "drl-raw": lambda: __import__("sim_vehicles.avoider.drl", fromlist=["DrlPolicy"]).DrlPolicy(),  # the learned policy alone
}


def make_avoider(name: str) -> Avoider:
    try:
        return AVOIDERS[name]()
    except KeyError:
        raise ValueError(f"unknown avoider {name!r} (known: {', '.join(sorted(AVOIDERS))})") from None


__all__ = ["AVOIDERS", "Avoider", "Command", "Neighbour", "Observation", "SafetyFilter", "StraightAvoider", "make_avoider"]
