"""The ground station's MAVLink 2 client: one UDP port per MAVLink network, vehicles told apart by system id.

A fleet of more than 250 vehicles is several networks (``utm_protocol.ports``): network n on the
first port plus n. Every method names a vehicle by its UAV id; the client sends on that UAV's
network with its system id there as the target, and keys what it hears by UAV id again.

A receiver thread parses every datagram on its own (``utm_protocol.datagrams``; one parser per
sender, so interleaved streams cannot corrupt each other), remembers each vehicle's address from
its traffic, keeps its latest state (heartbeat, mode, position, mission progress, status texts)
and hands messages to operations waiting for them. Operations follow the microservices on mavlink.io: commands are retried
until a COMMAND_ACK comes; mission uploads and read-backs (``gcs.transfers``) are answered on
the receiver thread itself, for many vehicles at once. Several vehicles can be served from
several threads at once.
"""

from __future__ import annotations

import collections
import math
import os
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.transfers import MissionJob, Transfer, TransferResult, Transfers  # noqa: E402
from utm_protocol import modes, signing  # noqa: E402
from utm_protocol.datagrams import parse_datagram  # noqa: E402
from utm_protocol.param_encoding import unpack  # noqa: E402
from utm_protocol.ports import SYSTEMS_PER_NETWORK, network_of, system_id_of, uav_id_of  # noqa: E402

MAX_TEXTS = 200  # STATUSTEXTs kept per vehicle
MAX_WIND_MPS = 200.0  # a WIND_COV above this is no measurement
MAX_SOURCES = 512  # senders with a parser of their own (the oldest forgotten first)
LINK_SWITCH_S = 5.0  # wall s a vehicle's link must be silent before its frames from another link id may move its address
TIMEOUT = 1.0  # seconds per try (mavlink.io suggests 1.5 s for missions; loopback links are faster)
RETRIES = 6
# one socket hears every vehicle of its network: the default buffer (208 KiB, about 150 small datagrams)
# overflows when hundreds of vehicles answer a burst of mission transfers while the receiver waits
# for the GIL; the kernel caps this at net.core.rmem_max
RECEIVE_BUFFER = 4 * 1024 * 1024


class LinkError(Exception):
    """An operation on a vehicle failed: the message says which vehicle and what."""


@dataclass
class VehicleState:
    system_id: int
    address: tuple[str, int] | None = None
    address_link: int | None = None  # with signing: the vehicle's link id whose frames set `address` (``_learn_address``)
    address_heard: float = 0.0  # wall time of the last frame of that link
    last_heartbeat: float = 0.0
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    lat: float = 0.0
    lon: float = 0.0
    relative_alt: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    position_time: float = 0.0
    mission_seq: int = 0
    mission_total: int = 0
    mission_state: int = 0
    reached: list[int] = field(default_factory=list)
    foreign_modes: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MAX_TEXTS))  # modes this station did not ask for
    param_values: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MAX_TEXTS))  # (name, value) announced
    texts: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MAX_TEXTS))  # (severity, text), the latest
    wind_reports: collections.deque = field(default_factory=lambda: collections.deque(maxlen=MAX_TEXTS))  # (vehicle's t s, m/s) from WIND_COV

    @property
    def in_mission_mode(self) -> bool:
        return self.custom_mode == modes.MISSION


class _Waiter:
    def __init__(self, system_id: int, match: Callable[[Any], bool]) -> None:
        self.system_id, self.match = system_id, match
        self.inbox: queue.Queue = queue.Queue()


class MavlinkClient:
    def __init__(self, port: int = 14550, host: str = "127.0.0.1", system_id: int = 255, component_id: int = 190,
                 secret: bytes | None = None, networks: int = 1) -> None:
        self.socks = []
        try:
            for n in range(networks):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: another process cannot share the port
                self.socks.append(sock)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
                sock.bind((host, port + n if port else 0))
                sock.settimeout(0.1)
        except OSError:
            for sock in self.socks:
                sock.close()
            raise
        self.sock = self.socks[0]
        self.port = self.sock.getsockname()[1]
        self.ports = [sock.getsockname()[1] for sock in self.socks]
        self.system_id, self.component_id = system_id, component_id
        self.encoder = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.secret = secret  # MAVLink 2 signing: what is sent is signed, and only signed vehicle traffic is believed
        if secret is not None:
            signing.sign(self.encoder, secret)
        # one replay state per network (a system id names one vehicle there), shared by every sender's parser
        self.guards = [signing.ReplayGuard() for _ in range(networks)]
        self.unsigned_dropped = 0
        self.commanded_mode: dict[int, int] = {}  # the custom mode this station last asked each vehicle for
        self.receive_failures = 0  # datagrams whose handling raised (a bug: counted, and the receiver goes on)
        self.vehicles: dict[int, VehicleState] = {}
        self._waiters: list[_Waiter] = []
        self._transfers: dict[int, Transfer] = {}  # UAV id -> its mission transfer under way
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._listeners: list[Callable[[int, Any], None]] = []
        self._running = True
        self._threads = [threading.Thread(target=self._receive_loop, args=(sock, n), name=f"mavlink-rx-{n}", daemon=True)
                         for n, sock in enumerate(self.socks)]
        for thread in self._threads:
            thread.start()
        self.heartbeating = True  # a ground station's HEARTBEAT to every vehicle it knows (their datalink check)
        self.heartbeat_period = 1.0  # wall s; the station sets liveness.heartbeat_period(speed-up): 1 Hz on the vehicles' clock
        self._beat = threading.Thread(target=self._heartbeat_loop, name="mavlink-hb", daemon=True)
        self._beat.start()

    def close(self) -> None:
        self._running = False
        for thread in self._threads:
            thread.join(timeout=2)
        self._beat.join(timeout=2)
        for sock in self.socks:
            sock.close()

    def __enter__(self) -> "MavlinkClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def on_message(self, listener: Callable[[int, Any], None]) -> None:
        """Call listener(system_id, msg) for every message (from the receiver thread)."""
        self._listeners.append(listener)

    # -- receiving -----------------------------------------------------------------------
    def _receive_loop(self, sock: socket.socket, network: int) -> None:
        """One network's receiver: its own parsers (one per sender, the latest MAX_SOURCES), shared with no other thread."""
        parsers: collections.OrderedDict[tuple[str, int], Any] = collections.OrderedDict()
        while self._running:
            try:
                data, address = sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                self._receive(parsers, data, address, network)
            except Exception:  # one datagram never takes the receiver down
                self.receive_failures += 1

    def _receive(self, parsers: collections.OrderedDict, data: bytes, address: tuple[str, int], network: int) -> None:
        parser = parsers.get(address)
        if parser is None:
            parser = parsers[address] = mavlink.MAVLink(None)
            parser.robust_parsing = True
            if self.secret is not None:
                signing.sign(parser, self.secret, guard=self.guards[network])
            if len(parsers) > MAX_SOURCES:
                parsers.popitem(last=False)
        else:
            parsers.move_to_end(address)
        try:
            messages = parse_datagram(parser, data)
        except Exception:
            return
        for msg in messages:
            if msg.get_type() != "BAD_DATA":
                self._handle(msg, address, network)

    def _handle(self, msg: Any, address: tuple[str, int], network: int = 0) -> None:
        source = msg.get_srcSystem()
        if source == self.system_id or not 1 <= source <= SYSTEMS_PER_NETWORK:
            return  # ourselves, or a station or tool (251-255): not a vehicle
        sysid = uav_id_of(network, source)
        if self.secret is not None and not getattr(msg, "_signed", False):
            self.unsigned_dropped += 1  # a forged STATUSTEXT or heartbeat from "a vehicle": not believed
            return
        kind = msg.get_type()
        with self._lock:
            state = self.vehicles.get(sysid)
            if state is None:
                if kind != "HEARTBEAT" or msg.get_srcComponent() != 1:
                    return  # a vehicle is known from its autopilot's heartbeat
                state = self.vehicles[sysid] = VehicleState(sysid)
            now = time.time()
            self._learn_address(state, msg, address, now)
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                state.last_heartbeat = now
                asked = self.commanded_mode.get(sysid)
                if msg.custom_mode != state.custom_mode and asked is not None and msg.custom_mode != asked:
                    state.foreign_modes.append(msg.custom_mode)  # judged as it arrives: a brief switch is not missed
                state.custom_mode = msg.custom_mode
                state.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                state.system_status = msg.system_status
            elif kind == "GLOBAL_POSITION_INT":
                state.lat, state.lon, state.relative_alt = msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0
                state.vx, state.vy = msg.vy / 100.0, msg.vx / 100.0  # east, north
                state.position_time = now
            elif kind == "MISSION_CURRENT":
                state.mission_seq, state.mission_total = msg.seq, msg.total
                state.mission_state = getattr(msg, "mission_state", 0)
            elif kind == "MISSION_ITEM_REACHED":
                if not state.reached or state.reached[-1] != msg.seq:
                    state.reached.append(msg.seq)
            elif kind == "STATUSTEXT":
                state.texts.append((msg.severity, msg.text))
            elif kind == "PARAM_VALUE":
                state.param_values.append((str(msg.param_id).rstrip("\x00"), unpack(msg.param_type, msg.param_value)))
            elif kind == "WIND_COV":
                speed, t = math.hypot(msg.wind_x, msg.wind_y), msg.time_usec / 1e6
                if math.isfinite(speed) and speed <= MAX_WIND_MPS:  # a measurement, not a number from the wire
                    state.wind_reports.append((t, speed))
            waiters = [w for w in self._waiters if w.system_id == sysid and w.match(msg)]
            transfer = self._transfers.get(sysid)
        if transfer is not None:
            transfer.hear(msg)  # answered here, on the receiver thread
        for w in waiters:
            w.inbox.put(msg)
        for listener in self._listeners:
            listener(sysid, msg)

    def _learn_address(self, state: VehicleState, msg: Any, address: tuple[str, int], now: float) -> None:
        """Where the station sends to this vehicle. Unsigned: its last sender. Signed (and so fresh on its
        stream): the sender of the link id it was first heard on; another link's frames move it only once
        that link has been silent ``LINK_SWITCH_S``, so a vehicle's signed heartbeat heard on its API port
        and relayed to the station does not draw the station's traffic to the relay."""
        if self.secret is None:
            state.address = address
            return
        link_id = getattr(msg, "_link_id", None)
        if state.address_link is None or link_id == state.address_link or now - state.address_heard > LINK_SWITCH_S:
            state.address, state.address_link, state.address_heard = address, link_id, now

    def _heartbeat_loop(self) -> None:
        beat = self.encoder.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        while self._running:
            if self.heartbeating:
                for system_id in list(self.vehicles):
                    try:
                        self.send(system_id, beat)
                    except (LinkError, OSError):
                        pass
            due = time.time() + self.heartbeat_period
            while time.time() < due:
                if not self._running:
                    return
                time.sleep(min(0.1, max(due - time.time(), 0.0)))

    # -- sending -------------------------------------------------------------------------
    def send(self, system_id: int, msg: Any) -> None:
        """Send `msg` to UAV `system_id` (its UAV id: the target is set to its system id on its network)."""
        state = self.vehicles.get(system_id)
        if state is None or state.address is None:
            raise LinkError(f"vehicle {system_id}: no heartbeat heard yet")
        network = network_of(system_id)
        if network >= len(self.socks):
            raise LinkError(f"vehicle {system_id}: on MAVLink network {network}, which this station does not serve")
        if hasattr(msg, "target_system"):
            msg.target_system = system_id_of(system_id)
        with self._send_lock:
            buf = msg.pack(self.encoder)
            self.encoder.seq = (self.encoder.seq + 1) % 256
            self.socks[network].sendto(buf, state.address)

    def _exchange(self, system_id: int, msg: Any, match: Callable[[Any], bool], timeout: float, retries: int, what: str) -> Any:
        """Send `msg` and wait for a matching answer, re-sending up to `retries` times."""
        waiter = _Waiter(system_id, match)
        with self._lock:
            self._waiters.append(waiter)
        try:
            for _ in range(retries + 1):
                self.send(system_id, msg)
                try:
                    return waiter.inbox.get(timeout=timeout)
                except queue.Empty:
                    continue
            raise LinkError(f"vehicle {system_id}: no answer to {what} after {retries + 1} tries")
        finally:
            with self._lock:
                self._waiters.remove(waiter)

    def wait_heartbeats(self, system_ids: list[int], timeout: float = 10.0,
                        on_wait: Callable[[list[int], float], None] | None = None) -> None:
        """Wait until every vehicle's heartbeat has been heard; ``on_wait(missing, seconds left)`` once a second meanwhile."""
        deadline = time.time() + timeout
        next_word = time.time() + 1.0
        while time.time() < deadline:
            if all(s in self.vehicles for s in system_ids):
                return
            if on_wait is not None and time.time() >= next_word:
                next_word += 1.0
                on_wait([s for s in system_ids if s not in self.vehicles], deadline - time.time())
            time.sleep(0.05)
        missing = [s for s in system_ids if s not in self.vehicles]
        shown = str(missing) if len(missing) <= 12 else f"{missing[:12]}... ({len(missing)} in all)"
        where = f"UDP port {self.port}" if len(self.ports) == 1 else f"UDP ports {self.ports[0]}-{self.ports[-1]}"
        raise LinkError(f"no heartbeat from vehicle(s) {shown} within {timeout:g} s on {where}")

    # -- commands ------------------------------------------------------------------------
    def command(self, system_id: int, command: int, *params: float, timeout: float = TIMEOUT, retries: int = RETRIES) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        ack = self._exchange(
            system_id,
            self.encoder.command_long_encode(system_id, 1, command, 0, *p),
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
            timeout, retries, f"command {command}",
        )
        return ack.result

    def command_accepted(self, system_id: int, what: str, command: int, *params: float) -> None:
        """Send a command and raise LinkError naming `what` unless the vehicle accepts it."""
        result = self.command(system_id, command, *params)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"vehicle {system_id}: {what} refused (MAV_RESULT {result})")

    def arm(self, system_id: int) -> None:
        self.command_accepted(system_id, "arming", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def set_current_item(self, system_id: int, seq: int) -> None:
        """MAV_CMD_DO_SET_MISSION_CURRENT: fly on from item `seq`."""
        self.command_accepted(system_id, f"current item {seq}", mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq)

    def hold(self, system_id: int) -> None:
        """PX4's AUTO.LOITER: hold where it is."""
        self.commanded_mode[system_id] = modes.LOITER
        self.command_accepted(system_id, "hold (AUTO.LOITER)", mavlink.MAV_CMD_DO_SET_MODE,
                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_LOITER)

    def reposition(self, system_id: int, lat: float, lon: float) -> None:
        """MAV_CMD_DO_REPOSITION: fly to (lat, lon) and hold there (AUTO.LOITER)."""
        self.commanded_mode[system_id] = modes.LOITER
        self.command_accepted(system_id, "reposition", mavlink.MAV_CMD_DO_REPOSITION, -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0,
                              float("nan"), lat, lon, float("nan"))

    def set_mission_mode(self, system_id: int) -> None:
        self.commanded_mode[system_id] = modes.MISSION
        self.command_accepted(system_id, "mission mode", mavlink.MAV_CMD_DO_SET_MODE,
                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_MISSION)

    # -- missions ------------------------------------------------------------------------
    def transfers(self, timeout: float = TIMEOUT, retries: int = RETRIES) -> Transfers:
        """Mission transfers to several vehicles at once, answered from the receiver thread (``gcs.transfers``)."""
        return Transfers(self.encoder, self.send, self._attach, self._detach, timeout, retries,
                         on_mode=lambda uav_id: self.commanded_mode.__setitem__(uav_id, modes.MISSION))

    def transfer_missions(self, jobs: dict[int, MissionJob], timeout: float = TIMEOUT, retries: int = RETRIES) -> dict[int, TransferResult]:
        """Run every vehicle's job side by side; the results by UAV id."""
        transfers = self.transfers(timeout, retries)
        for uav_id, job in jobs.items():
            transfers.start(uav_id, job)
        return transfers.wait()

    def _attach(self, transfer: Transfer) -> None:
        with self._lock:
            self._transfers[transfer.uav_id] = transfer

    def _detach(self, transfer: Transfer) -> None:
        with self._lock:
            if self._transfers.get(transfer.uav_id) is transfer:
                del self._transfers[transfer.uav_id]

    def _one_transfer(self, system_id: int, job: MissionJob, timeout: float, retries: int) -> TransferResult:
        result = self.transfer_missions({system_id: job}, timeout, retries)[system_id]
        if result.error is not None:
            raise LinkError(result.error)
        return result

    def upload_mission(self, system_id: int, items: list[Any], mission_type: int = 0, timeout: float = TIMEOUT, retries: int = RETRIES) -> None:
        """Upload MISSION_ITEM_INT messages (targets and seq already set); raises LinkError unless accepted."""
        self._one_transfer(system_id, MissionJob(items, read_back=False, mission_type=mission_type), timeout, retries)

    def download_mission(self, system_id: int, mission_type: int = 0, timeout: float = TIMEOUT, retries: int = RETRIES) -> list[Any]:
        return self._one_transfer(system_id, MissionJob(None, read_back=True, mission_type=mission_type), timeout, retries).items

    def clear_mission(self, system_id: int, mission_type: int = 0) -> int:
        ack = self._exchange(
            system_id, self.encoder.mission_clear_all_encode(system_id, 1, mission_type),
            lambda m: m.get_type() == "MISSION_ACK", TIMEOUT, RETRIES, "MISSION_CLEAR_ALL",
        )
        return ack.type

    def waypoint_item(self, system_id: int, seq: int, lat: float, lon: float, alt: float, acceptance: float = 0.0, mission_type: int = 0) -> Any:
        return self.encoder.mission_item_int_encode(
            system_id, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
            0.0, acceptance, 0.0, float("nan"), int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mission_type,
        )
