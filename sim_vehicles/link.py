"""UDP MAVLink 2 links of one vehicle, in PX4 SITL's multi-vehicle layout (``utm_protocol.ports``).

Each link answers whoever last sent it a packet that parses, so a tool may sit on any port, and
streams telemetry while someone is on the other end (``live``: a packet heard in the last
``PEER_TIMEOUT_S``); heartbeats always go out, so that a tool listening can find the vehicle. Every
datagram is parsed robustly and on its own (``utm_protocol.datagrams``): garbage, truncated packets
and bad checksums are counted and skipped, never raised, and a frame cut short cannot swallow the
next datagram.

What a vehicle sends at one instant (its telemetry of a tick) can go as one datagram of several
MAVLink packets, whole packets only and at most ``MAX_DATAGRAM`` bytes, as ArduPilot's packetised
UDP does; MAVSDK, pymavlink (MAVProxy) and QGroundControl parse every packet of a datagram. A
datagram costs a system call on each side, a packet only its encoding.
"""

from __future__ import annotations

import os
import socket
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from utm_protocol import signing  # noqa: E402
from utm_protocol.datagrams import parse_datagram  # noqa: E402

PEER_TIMEOUT_S = 5.0  # wall seconds: MAVSDK and QGroundControl heartbeat at 1 Hz
MAX_DATAGRAM = 1200  # bytes of MAVLink packets in one datagram: under the MTU of any path, never fragmented


class UdpLink:
    def __init__(self, name: str, host: str, local_port: int, remote_port: int, system_id: int, component_id: int = 1,
                 secret: bytes | None = None, link_id: int = 0, bind: str = "127.0.0.1",
                 guard: signing.ReplayGuard | None = None) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: nobody else may bind the port
        self.sock.bind((bind, local_port))
        self.sock.setblocking(False)
        self.remote = (host, remote_port)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        # MAVLink 2 signing with the fleet key: sends signed, learns peers only from fresh signed packets; `guard` is
        # the vehicle's one replay state, shared with its other links (a frame heard on one is a replay on all)
        self.signed = secret is not None
        self.guard = signing.sign(self.mav, secret, link_id, guard) if secret is not None else None
        self.bad_packets = 0
        self.sent = 0  # MAVLink packets
        self.datagrams = 0
        self._batch: list[bytes] | None = None  # packets held for one datagram (``start_batch``)
        self._batch_bytes = 0
        self.heard_at: float | None = None  # wall time of the last packet that parsed: someone is on the other end

    def live(self, wall: float) -> bool:
        """Whether a peer has spoken on this link lately (telemetry streams only to a live link)."""
        return self.heard_at is not None and wall - self.heard_at < PEER_TIMEOUT_S

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list[Any]:
        """Every MAVLink message waiting on the socket (answers go to the last sender)."""
        out = []
        while True:
            try:
                data, address = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            try:
                messages = parse_datagram(self.mav, data)
            except Exception:  # pymavlink raises on some malformed input despite robust parsing
                self.bad_packets += 1
                continue
            good = [msg for msg in messages if msg.get_type() != "BAD_DATA"]
            self.bad_packets += len(messages) - len(good)
            if good:
                self.heard_at = time.time()
            if any(getattr(msg, "_signed", False) for msg in good) if self.signed else good:
                self.remote = address  # answers go to the last sender of a packet that parses (with a key: signed and fresh)
            for msg in good:
                msg._address = address  # who sent it: an unsigned reader that is not this link's peer is answered aside
            out += good

    def _packed(self, msg: Any) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1
        return buf

    def send(self, msg: Any) -> None:
        buf = self._packed(msg)
        if self._batch is None:
            self._sendto(buf)
            return
        if self._batch and self._batch_bytes + len(buf) > MAX_DATAGRAM:
            self._sendto(b"".join(self._batch))
            self._batch, self._batch_bytes = [], 0
        self._batch.append(buf)
        self._batch_bytes += len(buf)

    def send_to(self, msg: Any, address: tuple[str, int]) -> None:
        """Send `msg` to `address` alone, now: an answer to someone who is not this link's peer."""
        self._sendto(self._packed(msg), address)

    def start_batch(self) -> None:
        """Hold what is sent until ``flush``: it goes out in as few datagrams as fit."""
        if self._batch is None:
            self._batch, self._batch_bytes = [], 0

    def flush(self) -> None:
        batch, self._batch = self._batch, None
        if batch:
            self._sendto(b"".join(batch))

    def _sendto(self, data: bytes, address: tuple[str, int] | None = None) -> None:
        try:
            self.sock.sendto(data, address or self.remote)
            self.datagrams += 1
        except OSError:
            pass  # nobody listening (ECONNREFUSED on loopback): telemetry is fire-and-forget

    def close(self) -> None:
        self.sock.close()
