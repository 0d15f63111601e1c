"""The vehicle's parameters for the MAVLink parameter microservice (mavlink.io/en/services/parameter.html).

A small, honest set: what the simulated vehicle actually uses. Values travel in PARAM_VALUE's
float field the way PX4 packs them (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32
parameter's four bytes are copied into the float's bytes, not converted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


from utm_protocol.avoiders import AVOIDER_CODES
from utm_protocol.param_encoding import INT32, REAL32, pack, unpack

__all__ = ["INT32", "REAL32", "Param", "ParamTable", "pack", "unpack", "vehicle_params"]


@dataclass
class Param:
    name: str
    kind: int
    value: float | int
    minimum: float
    maximum: float
    writable: bool = True
    description: str = ""


DLL_CONTINUE, DLL_HOLD, DLL_RETURN = 0, 1, 2  # NAV_DLL_ACT values (PX4: disabled, hold, return)


class ParamTable:
    """Ordered parameters; `on_change(name, value)` lets the vehicle apply a set value."""

    def __init__(self, params: list[Param], on_change: Callable[[str, float | int], None] = lambda n, v: None) -> None:
        self._params = params
        self._by_name = {p.name: p for p in params}
        self.on_change = on_change

    def __len__(self) -> int:
        return len(self._params)

    def __getitem__(self, name: str) -> float | int:
        return self._by_name[name].value

    def lookup(self, name: str, index: int) -> tuple[int, Param] | None:
        """By name, or by index when index >= 0 (PARAM_REQUEST_READ's rule)."""
        if index >= 0:
            return (index, self._params[index]) if index < len(self._params) else None
        param = self._by_name.get(name)
        return None if param is None else (self._params.index(param), param)

    def set(self, name: str, wire: float, kind: int) -> tuple[int, Param] | None:
        """Apply a PARAM_SET; an unknown, read-only or out-of-range value leaves the parameter as it was."""
        found = self.lookup(name, -1)
        if found is None:
            return None
        index, param = found
        value = unpack(param.kind, wire)
        if param.writable and param.minimum <= value <= param.maximum:
            param.value = value
            self.on_change(name, value)
        return index, param

    def encode(self, mav, index: int, param: Param):
        return mav.param_value_encode(param.name.encode(), pack(param.kind, param.value), param.kind, len(self._params), index)

    def all(self) -> list[tuple[int, Param]]:
        return list(enumerate(self._params))


def vehicle_params(system_id: int, max_speed: float, acceptance_radius: float, radius: float, sensing_range: float, avoider: str) -> list[Param]:
    return [
        Param("MAV_SYS_ID", INT32, system_id, 1, 250, writable=False, description="system id"),
        Param("MPC_XY_CRUISE", REAL32, max_speed, 0.1, 50.0, description="maximum horizontal speed (m/s)"),
        Param("NAV_ACC_RAD", REAL32, acceptance_radius, 0.05, 200.0, description="default waypoint acceptance radius (m)"),
        Param("UTM_RADIUS", REAL32, radius, 0.01, 50.0, writable=False, description="UAV radius r_i (m)"),
        Param("UTM_SENS_RANGE", REAL32, sensing_range, 0.0, 1000.0, description="sensing range for neighbours (m)"),
        Param("UTM_AVOIDER", INT32, AVOIDER_CODES.get(avoider, 0), 0, max(AVOIDER_CODES.values()), description="0 straight, 1 drl, 2 safe, 3 drl-raw"),
        Param("NAV_DLL_ACT", INT32, DLL_CONTINUE, DLL_CONTINUE, DLL_RETURN,
              description="on losing the station's heartbeat: 0 carry on, 1 hold (AUTO.LOITER), 2 return home and hold"),
        Param("COM_DL_LOSS_T", REAL32, 10.0, 1.0, 3600.0, description="simulated seconds without the station's heartbeat that count as a lost datalink"),
    ]
