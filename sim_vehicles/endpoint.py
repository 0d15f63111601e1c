"""The MAVLink face of a simulated vehicle: what standard tools (MAVSDK, MAVProxy, QGC) talk to.

It sends HEARTBEAT at 1 Hz (a quadrotor with PX4's autopilot id and custom-mode encoding, the
armed flag in base_mode) and telemetry streams whose rates SET_MESSAGE_INTERVAL changes:
SYS_STATUS (health bits), GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, GPS_RAW_INT,
EXTENDED_SYS_STATE, HOME_POSITION, MISSION_CURRENT (with its MAVLink 2 fields) and VFR_HUD,
plus MISSION_ITEM_REACHED and STATUSTEXT as things happen. It answers the mission service
(``mission.MissionServer``), the parameter service (``params.ParamTable``), every command with a
COMMAND_ACK (MAV_RESULT_UNSUPPORTED for the ones it does not know), and file-transfer requests
with a NAK so tools that probe for MAVLink FTP do not wait for it. Messages for other systems
are ignored. Rates are in wall-clock time; positions and time_boot_ms are in simulated time.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import numpy as np

from pymavlink.dialects.v20 import common as mavlink

from planner.geodesy import compass_degrees, ned_yaw
from sim_vehicles.clock import SimClock
from sim_vehicles.dynamics import Status
from sim_vehicles.link import UdpLink
from sim_vehicles.mission import MissionServer
from sim_vehicles.params import DLL_CONTINUE, DLL_HOLD, ParamTable, vehicle_params
from sim_vehicles.vehicle import Vehicle
from utm_protocol import modes, signing
from utm_protocol.avoiders import avoider_of_code
from utm_protocol.liveness import heartbeat_period, silence_limit
from utm_protocol.ports import Ports, network_of, system_id_of

DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 5.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 2.0,
    mavlink.MAVLINK_MSG_ID_WIND_COV: 2.0,  # the wind measured where the vehicle is (PX4 streams its estimate so)
}
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)
# no fence is present, and none is breached: ground stations (MAVProxy) read a clear geofence
# health bit as a breach even when the fence is absent
HEALTHY = SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
GEODETIC_MESSAGES = {mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT}
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that disarms in the air (PX4, ArduPilot)
MAX_STREAM_HZ = 50.0  # no stream faster than this, whatever SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM asks
REPLY_BUDGET = (400.0, 200.0)  # replies per link: a burst of 400, then 200 a second (telemetry is not counted)
FTP_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
FTP_ERR_UNKNOWN_COMMAND = 9


class Endpoint:
    def __init__(self, vehicle: Vehicle, instance: int, clock: SimClock, ports: Ports = Ports(), secret: bytes | None = None) -> None:
        self.vehicle = vehicle
        self.clock = clock
        self.system_id = system_id_of(vehicle.id)  # on its network: UAV 251 is system 1 of network 1 (``utm_protocol.ports``)
        self.guard = signing.ReplayGuard()  # one replay state for the vehicle, shared by its links
        self.links = [UdpLink(name, ports.host, local, remote, self.system_id, secret=secret, link_id=k, bind=ports.bind, guard=self.guard)
                      for k, (name, local, remote) in enumerate(ports.for_instance(instance, network_of(vehicle.id)))]
        self.signed = secret is not None
        self.unsigned_refused = 0  # commands, missions and parameter writes refused for want of a good signature
        self._unsigned_sources: set[tuple[int, int]] = set()
        self.mav = self.links[0].mav  # message encoder (sequence numbers are per link)
        self.missions = MissionServer(self.mav, vehicle.validate, self._on_plan_replaced, vehicle.validate_plan)
        self.params = ParamTable(
            vehicle_params(self.system_id, vehicle.uav.max_speed, vehicle.acceptance_radius, vehicle.uav.radius,
                           vehicle.scenario.vehicles.sensing_range, vehicle.avoider.name),
            self._on_param,
        )
        # stream rates per link, as PX4 keeps them per MAVLink instance: a station that turns a stream off
        # turns it off for itself, not for the MAVSDK on the API link
        self.rates: dict[str, dict[int, float]] = {link.name: dict(DEFAULT_RATES_HZ) for link in self.links}
        self.next_due: dict[str, dict[int, float]] = {link.name: {} for link in self.links}
        self.next_heartbeat = 0.0
        self.mission_changed = True
        self.handled = 0
        self.refused = 0  # messages refused as malformed (non-finite or out-of-range fields)
        self.station_heard: float | None = None  # wall time of the station's last heartbeat
        self._checked_at: float | None = None  # wall time of the last datalink check (a long gap: this process was paused)
        self.datalink_lost = False
        self.replies_dropped = 0  # replies beyond the reply budget
        self._budget = {link.name: [REPLY_BUDGET[0], 0.0] for link in self.links}  # tokens, last refill (wall)
        self._geo_key: tuple[float, float, float] | None = None
        self._geo = (0.0, 0.0, 0.0, 0.0)
        self._wake = 0.0  # wall time of the next thing due in `tick` (0: look now)

    def close(self) -> None:
        for link in self.links:
            link.close()

    # -- callbacks from the services -----------------------------------------------------
    def _on_plan_replaced(self, mission_type: int) -> None:
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.vehicle.set_mission(self.missions.mission)
            self.mission_changed = True

    def _on_param(self, name: str, value: float | int) -> None:
        if name == "MPC_XY_CRUISE":
            self.vehicle.cruise_speed = min(float(value), self.vehicle.uav.max_speed)
        elif name == "NAV_ACC_RAD":
            self.vehicle.acceptance_radius = float(value)
        elif name == "UTM_SENS_RANGE":
            self.vehicle.set_sensing_range(float(value))
        elif name == "UTM_AVOIDER":
            chosen = avoider_of_code(int(value))
            if chosen is not None:
                self.vehicle.use_avoider(chosen)

    # -- incoming ------------------------------------------------------------------------
    def poll(self, wall: float) -> None:
        for link in self.links:
            replies = _Budgeted(link, self)
            for msg in link.receive():
                self._wake = 0.0  # a peer spoke: its link may have come alive, or its streams changed
                try:
                    self._dispatch(msg, self._answer_aside(link, msg) or replies, wall)
                except (ValueError, OverflowError, TypeError, AttributeError, IndexError, KeyError, struct.error):
                    # a field the checks below did not foresee: refused, never raised into the fleet's loop
                    self.refused += 1

    def _answer_aside(self, link: UdpLink, msg: Any) -> "_Budgeted | None":
        """With a key, an unsigned reader that is not the link's peer (someone else writing to the station's
        port, say) is answered at its own address and may change none of the link's streams: what the
        station hears stays the station's."""
        address = getattr(msg, "_address", None)
        if not self.signed or getattr(msg, "_signed", False) or address is None or address == link.remote:
            return None
        return _Budgeted(link, self, to=address)

    def spend_reply(self, link: UdpLink) -> bool:
        """Whether `link` may send one more reply now (a token bucket per link)."""
        bucket = self._budget[link.name]
        burst, rate = REPLY_BUDGET
        now = time.monotonic()
        bucket[0] = min(burst, bucket[0] + max(now - bucket[1], 0.0) * rate)
        bucket[1] = now
        if bucket[0] < 1.0:
            self.replies_dropped += 1
            return False
        bucket[0] -= 1.0
        return True

    def _for_me(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.system_id) and msg.get_srcSystem() != self.system_id

    def _dispatch(self, msg: Any, link: Any, wall: float) -> None:
        if not self._for_me(msg):
            return
        kind = msg.get_type()
        self.handled += 1
        if self.signed and not getattr(msg, "_signed", False) and not signing.read_only(msg):
            self._refuse_unsigned(msg)
            return
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self._station_heartbeat()
            return
        if kind.startswith("MISSION_") and kind != "MISSION_ACK":
            if kind == "MISSION_SET_CURRENT":
                self.vehicle.set_current(msg.seq)
                link.send(self._mission_current())
                return
            for reply in self.missions.handle(msg, link, wall):
                link.send(reply)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, link)
        elif kind == "PARAM_REQUEST_LIST":
            for index, param in self.params.all():
                link.send(self.params.encode(self.mav, index, param))
        elif kind == "PARAM_REQUEST_READ":
            found = self.params.lookup(msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id, msg.param_index)
            if found:
                link.send(self.params.encode(self.mav, *found))
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            before = self.params.lookup(name, -1)
            value = before[1].value if before else None
            found = self.params.set(name, msg.param_value, msg.param_type)
            if found and found[1].value != value:
                self.broadcast(self.params.encode(self.mav, *found))  # a change is announced on every link, as PX4 does
            elif found:
                link.send(self.params.encode(self.mav, *found))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            link.send(self._ftp_nak(msg))
        elif kind == "REQUEST_DATA_STREAM":
            if msg.start_stop and msg.req_message_rate > 0 and not link.aside:
                rates = self.rates[link.name]
                for msg_id in rates:
                    rates[msg_id] = min(float(msg.req_message_rate), MAX_STREAM_HZ)

    # -- commands ------------------------------------------------------------------------
    def _command(self, msg: Any, link: Any) -> None:
        c = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        after: list[Any] = []
        try:
            if link.aside and c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                result = mavlink.MAV_RESULT_DENIED  # the link's streams are its peer's to set
            else:
                result = self._run_command(c, p, msg, after, link.name)
        except (ValueError, OverflowError):  # a parameter it uses is not a number it can take (NaN, inf, huge)
            result, after = mavlink.MAV_RESULT_DENIED, []
            self.refused += 1
        link.send(self.mav.command_ack_encode(c, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        for reply in after:
            link.send(reply)

    def _run_command(self, c: int, p: list[float], msg: Any, after: list[Any], link: str) -> int:
        """One command's result (MAV_RESULT) on `link`; replies to send after its COMMAND_ACK go to `after`."""
        result = mavlink.MAV_RESULT_UNSUPPORTED
        v = self.vehicle
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                raise ValueError("arm/disarm needs param1 0 or 1")
            if p[0] >= 0.5:
                result = mavlink.MAV_RESULT_ACCEPTED if v.arm() else mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            elif v.body.status in (Status.FLYING, Status.DONE) and not (math.isfinite(p[1]) and int(p[1]) == FORCE_DISARM):
                result = mavlink.MAV_RESULT_DENIED  # in the air: only with PX4's force value
            else:
                v.disarm()
                result = mavlink.MAV_RESULT_ACCEPTED
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            ok = (0 <= p[1] <= 255 and 0 <= p[2] <= 255 and int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                  and v.set_mode(int(p[1]), int(p[2])))
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
            if ok:
                self.broadcast(self._heartbeat())  # every link sees the new mode at once, not at the next second
            else:
                after.append(self._heartbeat())
        elif c == mavlink.MAV_CMD_MISSION_START:
            ok = 0 <= p[0] <= 65535 and v.start_mission(int(p[0]))
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
        elif c == mavlink.MAV_CMD_DO_REPOSITION:
            target = self._reposition_target(msg)
            result = mavlink.MAV_RESULT_DENIED if target is None else (
                mavlink.MAV_RESULT_ACCEPTED if v.reposition(target) else mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
            after.append(self._heartbeat())
        elif c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            result = mavlink.MAV_RESULT_ACCEPTED if 0 <= p[0] <= 65535 and v.set_current(int(p[0])) else mavlink.MAV_RESULT_DENIED
            after.append(self._mission_current())
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if not 0 <= p[0] <= 65535:
                raise ValueError("REQUEST_MESSAGE needs a message id")
            reply = self._message(int(p[0]))
            result = mavlink.MAV_RESULT_ACCEPTED if reply is not None else mavlink.MAV_RESULT_UNSUPPORTED
            after += [reply] if reply is not None else []
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = mavlink.MAV_RESULT_ACCEPTED
            after.append(self._autopilot_version())
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, int(p[0]), p[1]) if 0 <= p[0] <= 65535 else mavlink.MAV_RESULT_DENIED
        elif c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if 0 <= p[0] <= 65535 else -1
            if msg_id in self.rates[link]:
                result = mavlink.MAV_RESULT_ACCEPTED
                rate = self.rates[link][msg_id]
                after.append(self.mav.message_interval_encode(msg_id, int(1e6 / rate) if rate > 0 else -1))
        return result

    def _reposition_target(self, msg: Any) -> np.ndarray | None:
        """DO_REPOSITION's position in local metres (COMMAND_INT: x, y in degE7; COMMAND_LONG: params 5, 6 in
        degrees), or None when it is not a finite point inside the world."""
        if msg.get_type() == "COMMAND_INT":
            lat, lon = msg.x / 1e7, msg.y / 1e7
        else:
            lat, lon = msg.param5, msg.param6
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        x, y, _ = self.vehicle.frame.to_local(lat, lon)
        x_min, x_max, y_min, y_max = self.vehicle.scenario.bounds
        return np.array([x, y]) if x_min <= x <= x_max and y_min <= y <= y_max else None

    def _set_interval(self, link: str, msg_id: int, interval_us: float) -> int:
        if not math.isfinite(interval_us):
            raise ValueError("SET_MESSAGE_INTERVAL needs an interval")
        if msg_id not in DEFAULT_RATES_HZ:
            return mavlink.MAV_RESULT_UNSUPPORTED
        rates = self.rates[link]
        if interval_us == 0:
            rates[msg_id] = DEFAULT_RATES_HZ[msg_id]
        elif interval_us < 0:
            rates[msg_id] = 0.0
        else:
            rates[msg_id] = min(1e6 / interval_us, MAX_STREAM_HZ)
        self.next_due[link].pop(msg_id, None)
        return mavlink.MAV_RESULT_ACCEPTED

    def _ftp_nak(self, msg: Any) -> Any:
        payload = bytes(msg.payload)
        seq = struct.unpack_from("<H", payload, 0)[0] if len(payload) >= 2 else 0
        session = payload[2] if len(payload) > 2 else 0
        opcode = payload[3] if len(payload) > 3 else 0
        error = FTP_ERR_FILE_NOT_FOUND if opcode in (4, 5, 6, 11, 14) else FTP_ERR_UNKNOWN_COMMAND  # open/list/create -> not found
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0)
        body = (header + bytes([error])).ljust(251, b"\x00")
        return self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), list(body))

    # -- outgoing ------------------------------------------------------------------------
    def broadcast(self, msg: Any) -> None:
        for link in self.links:
            link.send(msg)

    def tick(self, wall: float) -> None:
        """Send what is due: mission re-requests, the vehicle's events, heartbeat and streams (these only
        on links a peer has spoken on lately: encoding telemetry nobody reads is most of a fleet's cost),
        as few datagrams per link as they fit in. A tick with nothing due returns at once (a fleet ticks
        every endpoint a hundred times a second, and most ticks of most endpoints have nothing to send).

        Events go first: a streamed MISSION_CURRENT that already shows the mission complete must
        not overtake the MISSION_ITEM_REACHED of its last item (MAVSDK then reports the mission
        finished before it counts the item reached).
        """
        events = self.vehicle.events
        if wall < self._wake and not (self.mission_changed or events.reached or events.messages or self.missions.upload):
            return
        for link in self.links:
            link.start_batch()
        try:
            self._send_due(wall)
        finally:
            for link in self.links:
                link.flush()
        self._wake = self._next_due(wall)

    def _next_due(self, wall: float) -> float:
        """The wall time of the next heartbeat, stream message or datalink check, after the tick at `wall`."""
        wake = self.next_heartbeat
        for link in self.links:
            if link.live(wall):  # a link that is not live wakes the tick when its peer speaks (`poll`)
                due = self.next_due[link.name]
                wake = min([wake, *(due.get(m, 0.0) for m, rate in self.rates[link.name].items() if rate > 0)])
        if self.station_heard is not None and not self.datalink_lost:
            lost_at = self.station_heard + silence_limit(float(self.params["COM_DL_LOSS_T"]), self.clock.speedup)
            if lost_at > wall:
                wake = min(wake, lost_at)
        return wake

    def _send_due(self, wall: float) -> None:
        for peer, msg in self.missions.poll(wall):
            peer.send(msg)
        self._check_datalink()
        events = self.vehicle.events.take()
        for seq in events.reached:
            self.broadcast(self.mav.mission_item_reached_encode(seq))
            self.broadcast(self._mission_current())
        for severity, text in events.messages:
            self.broadcast(self.mav.statustext_encode(severity, text.encode()[:50]))
        if self.mission_changed:
            self.mission_changed = False
            self.broadcast(self._mission_current())
        if wall >= self.next_heartbeat:
            self.broadcast(self._heartbeat())
            self.next_heartbeat = wall + heartbeat_period(self.clock.speedup)
        made: dict[int, Any] = {}  # each stream's message of this tick, encoded once for every link it is due on
        for link in self.links:
            if not link.live(wall):
                continue
            due = self.next_due[link.name]
            for msg_id, rate in self.rates[link.name].items():
                if rate <= 0 or wall < due.get(msg_id, 0.0):
                    continue
                due[msg_id] = wall + 1.0 / rate
                if msg_id not in made:
                    made[msg_id] = self._message(msg_id)
                if made[msg_id] is not None:
                    link.send(made[msg_id])

    def _refuse_unsigned(self, msg: Any) -> None:
        """Drop a message that would change something and is not signed with the fleet key; say so once per source."""
        self.unsigned_refused += 1
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if source not in self._unsigned_sources and len(self._unsigned_sources) < 64:
            self._unsigned_sources.add(source)
            self.vehicle.events.messages.append(
                (mavlink.MAV_SEVERITY_WARNING, f"UAV {self.vehicle.id}: unsigned {msg.get_type()[:14]} from {source[0]}/{source[1]}"))

    def _station_heartbeat(self) -> None:
        self.station_heard = time.time()
        if self.datalink_lost:
            self.datalink_lost = False
            self.vehicle.events.messages.append((mavlink.MAV_SEVERITY_INFO, f"UAV {self.vehicle.id} datalink regained"))

    def _check_datalink(self) -> None:
        """PX4's datalink-loss failsafe: no station heartbeat for COM_DL_LOSS_T (simulated s, ``liveness``) in the air -> NAV_DLL_ACT."""
        action = int(self.params["NAV_DLL_ACT"])
        v = self.vehicle
        now, limit = time.time(), silence_limit(float(self.params["COM_DL_LOSS_T"]), self.clock.speedup)
        if self._checked_at is not None and now - self._checked_at > limit and self.station_heard is not None:
            self.station_heard = max(self.station_heard, now)  # this process itself stood still (paused): the silence was its own
        self._checked_at = now
        if action == DLL_CONTINUE or self.station_heard is None or self.datalink_lost or v.body.status != Status.FLYING:
            return
        if now - self.station_heard <= limit:
            return
        self.datalink_lost = True
        if action == DLL_HOLD:
            v.set_mode(modes.MAIN_AUTO, modes.AUTO_LOITER)
            what = "holding"
        else:
            v.reposition(v.home)
            what = "returning home"
        v.events.messages.append((mavlink.MAV_SEVERITY_CRITICAL, f"UAV {self.vehicle.id} datalink lost: {what}"))

    def _heartbeat(self) -> Any:
        v = self.vehicle
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if v.in_mission_mode:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.body.status == Status.CRASHED:
            state = mavlink.MAV_STATE_EMERGENCY
        else:
            state = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, v.mode, state, 3)

    def _mission_current(self) -> Any:
        v = self.vehicle
        total = len(v.items)
        seq = min(v.current, max(total - 1, 0))
        mode = 1 if v.in_mission_mode else 2
        return self.mav.mission_current_encode(seq, total, v.mission_state(), mode)

    def _autopilot_version(self) -> Any:
        uid = 0x5554_4D00 + self.vehicle.id
        return self.mav.autopilot_version_encode(
            CAPABILITIES, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
        )

    def geodetic_key(self) -> tuple[float, float, float]:
        """(x, y, height above home): what the geodetic position is converted from."""
        v, b = self.vehicle, self.vehicle.body
        return b.x, b.y, (v.altitude if v.armed else 0.0)

    def geodetic_due(self, wall: float) -> bool:
        """Whether this tick sends a message with a geodetic position converted from a new local one."""
        return wall >= self._wake and self._geo_key != self.geodetic_key() and any(
            self.rates[link.name].get(m, 0) > 0 and wall >= self.next_due[link.name].get(m, 0.0)
            for link in self.links if link.live(wall) for m in GEODETIC_MESSAGES)

    def prime_geodetic(self, key: tuple[float, float, float], geodetic: tuple[float, float, float]) -> None:
        """The conversion of `key`, done for many vehicles at once by the fleet."""
        self._geo_key, self._geo = key, (*geodetic, key[2])

    def _geodetic(self) -> tuple[float, float, float, float]:
        """(lat, lon, alt, height above home) of the vehicle, converted once per position."""
        key = self.geodetic_key()
        if self._geo_key != key:
            self._geo_key, self._geo = key, (*self.vehicle.frame.to_geodetic(*key), key[2])
        return self._geo

    def _message(self, msg_id: int) -> Any:
        """One message by id, or None for one this vehicle does not produce."""
        v, b, clock = self.vehicle, self.vehicle.body, self.clock
        if msg_id in GEODETIC_MESSAGES:
            lat, lon, alt, up = self._geodetic()
        else:
            up = v.altitude if v.armed else 0.0
        boot = clock.boot_ms()
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = HEALTHY if b.status != Status.CRASHED else 0
            return self.mav.sys_status_encode(SENSORS, SENSORS, health, 250, 16000, -1, 95, 0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            hdg = int(compass_degrees(b.heading) * 100)
            return self.mav.global_position_int_encode(
                boot, int(round(lat * 1e7)), int(round(lon * 1e7)), int(alt * 1000), int(up * 1000),
                int(b.vy * 100), int(b.vx * 100), 0, hdg,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            hx, hy = v.home
            return self.mav.local_position_ned_encode(boot, b.y - hy, b.x - hx, -up, b.vy, b.vx, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return self.mav.attitude_encode(boot, 0.0, 0.0, ned_yaw(b.heading), 0.0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self.mav.gps_raw_int_encode(
                clock.usec(), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(alt * 1000), 80, 120, int(math.hypot(b.vx, b.vy) * 100), 65535, 14,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR if v.armed else mavlink.MAV_LANDED_STATE_ON_GROUND
            return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            hlat, hlon, halt = v.frame.to_geodetic(*v.home)
            return self.mav.home_position_encode(
                int(round(hlat * 1e7)), int(round(hlon * 1e7)), int(halt * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            speed = math.hypot(b.vx, b.vy)
            return self.mav.vfr_hud_encode(speed, speed, int(compass_degrees(b.heading)) % 360, 50 if v.armed else 0,
                                           v.frame.alt0 + up, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msg_id == mavlink.MAVLINK_MSG_ID_WIND_COV:
            # the wind model gives a speed and no direction: carried as wind from the north; time_usec is the vehicle's clock
            return self.mav.wind_cov_encode(clock.usec(), v.wind_here(), 0.0, 0.0, 0.0, 0.0, v.frame.alt0 + up, 0.0, 0.0)
        return None


def convert_positions(endpoints: list[Endpoint], wall: float) -> None:
    """The geodetic positions this tick will send, converted in one pymap3d call for all the vehicles
    (they share the scenario's frame; pymap3d's cost is per call, not per point)."""
    due = [e for e in endpoints if e.geodetic_due(wall)]
    if len(due) < 2:
        return  # one (or none) converts itself
    keys = np.array([e.geodetic_key() for e in due])
    lat, lon, alt = due[0].vehicle.frame.to_geodetic_many(keys[:, 0], keys[:, 1], keys[:, 2])
    for e, key, point in zip(due, keys, zip(lat, lon, alt)):
        e.prime_geodetic(tuple(float(k) for k in key), tuple(float(p) for p in point))


class _Budgeted:
    """A link as the handlers see it: replies beyond the endpoint's reply budget are dropped."""

    def __init__(self, link: UdpLink, endpoint: Endpoint, to: tuple[str, int] | None = None) -> None:
        self.link, self.endpoint, self.to = link, endpoint, to
        self.name = link.name
        self.aside = to is not None  # answering someone who is not the link's peer, at its own address

    def send(self, msg: Any) -> None:
        if not self.endpoint.spend_reply(self.link):
            return
        if self.to is None:
            self.link.send(msg)
        else:
            self.link.send_to(msg, self.to)
