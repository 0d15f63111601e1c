"""Onboard avoiders: each turns a vehicle's view of its surroundings into a control of eq. 2."""

from __future__ import annotations

from sim_vehicles.avoider.base import Avoider, Command, Neighbour, NeighbourList, Observation
from sim_vehicles.avoider.factory import AVOIDERS, AvoiderSettings, make_avoider
from sim_vehicles.avoider.safety import SafetyFilter
from sim_vehicles.avoider.straight import StraightAvoider

__all__ = ["AVOIDERS", "Avoider", "AvoiderSettings", "Command", "Neighbour", "NeighbourList", "Observation", "SafetyFilter", "StraightAvoider",
           "make_avoider"]
