"""UDP MAVLink 2 links of one vehicle, in PX4 SITL's multi-vehicle layout.

Instance i (system id i + 1) has two links: the ground-station link, bound to 18570 + i and
sending to 14550, and the API link (MAVSDK, offboard tools), bound to 14580 + i and sending to
14540 + i. Each link answers whoever last spoke to it, so a tool may sit on any port. Every
datagram is parsed robustly: garbage, truncated packets and bad checksums are counted and
skipped, never raised.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


@dataclass(frozen=True)
class Ports:
    """Base ports of the layout; instance i adds i to the per-instance ones."""

    gcs_remote: int = 14550
    api_remote_base: int = 14540
    gcs_local_base: int = 18570
    api_local_base: int = 14580
    host: str = "127.0.0.1"

    @classmethod
    def from_base(cls, base: int, count: int = 10) -> "Ports":
        """`--base-port P`: API clients on P + i and the ground station on P + max(10, count),
        as 14540 + i and 14550; the vehicles bind P + 4030 + i and P + 2 * span + i."""
        span = max(10, count)
        return cls(base + span, base, base + 4030, base + 2 * span)

    def for_instance(self, i: int) -> list[tuple[str, int, int]]:
        return [("gcs", self.gcs_local_base + i, self.gcs_remote), ("api", self.api_local_base + i, self.api_remote_base + i)]

    def check(self, count: int) -> None:
        """Raise ValueError if `count` instances would share a port."""
        used: dict[int, str] = {}
        for i in range(count):
            for name, local, remote in self.for_instance(i):
                for port, what in ((local, f"vehicle {i + 1} {name} link"), (remote, f"{name} clients of vehicle {i + 1}")):
                    if port in used and not (what.startswith("gcs clients") and used[port].startswith("gcs clients")):
                        raise ValueError(f"port {port} is used by both the {used[port]} and the {what}: choose another --base-port")
                    used.setdefault(port, what)


class UdpLink:
    def __init__(self, name: str, host: str, local_port: int, remote_port: int, system_id: int, component_id: int = 1) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, local_port))
        self.sock.setblocking(False)
        self.remote = (host, remote_port)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.bad_packets = 0
        self.sent = 0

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
            self.remote = address
            try:
                messages = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some malformed input despite robust parsing
                self.bad_packets += 1
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self.bad_packets += 1
                else:
                    out.append(msg)

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.remote)
            self.sent += 1
        except OSError:
            pass  # nobody listening (ECONNREFUSED on loopback): telemetry is fire-and-forget

    def close(self) -> None:
        self.sock.close()
