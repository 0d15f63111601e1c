"""The vehicle side of the MAVLink mission microservice (mavlink.io/en/services/mission.html).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) ... -> MISSION_ITEM_INT(seq) -> MISSION_ACK.
The vehicle re-requests an item that does not come within ``REQUEST_TIMEOUT`` and gives up
(MAV_MISSION_OPERATION_CANCELLED) after ``MAX_RETRIES``; a duplicate item is answered by
requesting the expected one again. A new plan replaces the old one only once every item has
arrived and passed validation: an invalid item ends the upload with its MISSION_ACK error, as
does a whole plan that fails the plan's own check once it has arrived (PX4 checks a mission's
feasibility then), and the old plan stays. Download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST_INT(seq)
-> MISSION_ITEM_INT. Clear: MISSION_CLEAR_ALL -> MISSION_ACK. The mission, fence and rally
plans are kept apart by mission_type. Pure protocol logic: messages in, messages out; the
endpoint owns the sockets.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

REQUEST_TIMEOUT = 0.4  # seconds (wall) before an item is requested again
MAX_RETRIES = 10
TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY)


@dataclass(frozen=True)
class MissionItem:
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # latitude * 1e7 in the global frames
    y: int  # longitude * 1e7
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, msg: Any) -> "MissionItem":
        """The item of a MISSION_ITEM(_INT); ValueError for a position that is not a finite number."""
        if msg.get_type() == "MISSION_ITEM":  # the float form: degrees
            if not (math.isfinite(msg.x) and math.isfinite(msg.y) and abs(msg.x) <= 90 and abs(msg.y) <= 180):
                raise ValueError(f"item {msg.seq}: latitude/longitude {msg.x}, {msg.y} is not a position")
            x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                   msg.param1, msg.param2, msg.param3, msg.param4, x, y, float(msg.z), getattr(msg, "mission_type", 0))

    def encode(self, mav: Any, target_system: int, target_component: int) -> Any:
        return mav.mission_item_int_encode(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type,
        )


@dataclass
class _Upload:
    peer: Any
    system: int
    component: int
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request: float = 0.0
    retries: int = 0


Validator = Callable[[MissionItem], int | None]  # a MAV_MISSION_RESULT error, or None when valid
PlanValidator = Callable[[list[MissionItem]], int | None]  # the same for a whole plan, once it has arrived


class MissionServer:
    """Holds the plans and runs one upload at a time."""

    def __init__(self, mav: Any, validate: Validator, on_replaced: Callable[[int], None] = lambda t: None,
                 validate_plan: PlanValidator = lambda items: None) -> None:
        self.mav = mav
        self.validate = validate
        self.validate_plan = validate_plan
        self.on_replaced = on_replaced
        self.plans: dict[int, list[MissionItem]] = {t: [] for t in TYPES}
        self.upload: _Upload | None = None
        self.last_ack: tuple[Any, int, int, int] | None = None  # (peer, system, component, type) of the last accepted upload

    @property
    def mission(self) -> list[MissionItem]:
        return self.plans[mavlink.MAV_MISSION_TYPE_MISSION]

    def _ack(self, system: int, component: int, result: int, mission_type: int) -> Any:
        return self.mav.mission_ack_encode(system, component, result, mission_type)

    def _request(self, up: _Upload) -> Any:
        return self.mav.mission_request_int_encode(up.system, up.component, len(up.items), up.mission_type)

    def handle(self, msg: Any, peer: Any, now: float) -> list[Any]:
        """Messages to send back to `peer` in answer to `msg`."""
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mission_type = getattr(msg, "mission_type", 0)
        if kind == "MISSION_COUNT":
            return self._start_upload(peer, src_sys, src_comp, mission_type, msg.count, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._receive_item(msg, peer, src_sys, src_comp, now)
        if kind == "MISSION_REQUEST_LIST":
            if mission_type not in self.plans:
                return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            return [self.mav.mission_count_encode(src_sys, src_comp, len(self.plans[mission_type]), mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            plan = self.plans.get(mission_type, [])
            if not 0 <= msg.seq < len(plan):
                return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
            return [plan[msg.seq].encode(self.mav, src_sys, src_comp)]
        if kind == "MISSION_CLEAR_ALL":
            types = TYPES if mission_type == mavlink.MAV_MISSION_TYPE_ALL else (mission_type,)
            if not all(t in self.plans for t in types):
                return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            for t in types:
                self.plans[t] = []
                self.on_replaced(t)
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        return []

    def _start_upload(self, peer: Any, system: int, component: int, mission_type: int, count: int, now: float) -> list[Any]:
        if mission_type not in self.plans:
            return [self._ack(system, component, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        up = self.upload
        if up is not None and (up.system, up.component) != (system, component) and now - up.last_request < REQUEST_TIMEOUT * MAX_RETRIES:
            return [self._ack(system, component, mavlink.MAV_MISSION_DENIED, mission_type)]  # another client is uploading
        if count == 0:
            self.upload = None
            self.plans[mission_type] = []
            self.on_replaced(mission_type)
            return [self._ack(system, component, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        if count > 65535:
            return [self._ack(system, component, mavlink.MAV_MISSION_NO_SPACE, mission_type)]
        self.upload = _Upload(peer, system, component, mission_type, count, last_request=now)
        return [self._request(self.upload)]

    def _receive_item(self, msg: Any, peer: Any, system: int, component: int, now: float) -> list[Any]:
        up = self.upload
        mission_type = getattr(msg, "mission_type", 0)
        if up is None or (up.system, up.component) != (system, component) or up.mission_type != mission_type:
            done = self.last_ack
            if done and done[1:] == (system, component, mission_type) and msg.seq == len(self.plans[mission_type]) - 1:
                return [self._ack(system, component, mavlink.MAV_MISSION_ACCEPTED, mission_type)]  # our ACK was lost
            return []
        up.peer = peer
        if msg.seq != len(up.items):
            up.last_request = now
            return [self._request(up)]  # duplicate or out of order: ask again for the one we need
        try:
            item = MissionItem.from_message(msg)
        except ValueError:
            self.upload = None
            return [self._ack(system, component, mavlink.MAV_MISSION_INVALID, mission_type)]
        error = self.validate(item)
        if error is not None:
            self.upload = None
            return [self._ack(system, component, error, mission_type)]
        up.items.append(item)
        up.retries = 0
        up.last_request = now
        if len(up.items) < up.count:
            return [self._request(up)]
        self.upload = None
        error = self.validate_plan(up.items)
        if error is not None:
            return [self._ack(system, component, error, mission_type)]
        self.plans[mission_type] = up.items
        self.last_ack = (peer, system, component, mission_type)
        self.on_replaced(mission_type)
        return [self._ack(system, component, mavlink.MAV_MISSION_ACCEPTED, mission_type)]

    def poll(self, now: float) -> list[tuple[Any, Any]]:
        """Re-requests (and a final cancel) due by `now`, as (peer, message) pairs."""
        up = self.upload
        if up is None or now - up.last_request < REQUEST_TIMEOUT:
            return []
        if up.retries >= MAX_RETRIES:
            self.upload = None
            return [(up.peer, self._ack(up.system, up.component, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type))]
        up.retries += 1
        up.last_request = now
        return [(up.peer, self._request(up))]
