"""The UDP port layout of a fleet: PX4 SITL's multi-vehicle convention.

Instance i (system id i + 1 in PX4; here the UAV's id) has two links: the ground-station link,
bound to 18570 + i and sending to 14550 (QGroundControl, `gcs`), and the API link, bound to
14580 + i and sending to 14540 + i (MAVSDK, MAVProxy, offboard tools). ``Ports.from_base(P)``
moves the whole layout so that several fleets can run on one host.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, replace

PX4_GCS_PORT = 14550
PX4_API_BASE = 14540
PX4_GCS_LOCAL_BASE = 18570
PX4_API_LOCAL_BASE = 14580


@dataclass(frozen=True)
class Ports:
    """Base ports of the layout; instance i adds i to the per-instance ones."""

    gcs_remote: int = PX4_GCS_PORT
    api_remote_base: int = PX4_API_BASE
    gcs_local_base: int = PX4_GCS_LOCAL_BASE
    api_local_base: int = PX4_API_LOCAL_BASE
    host: str = "127.0.0.1"  # where the ground station and API clients are
    bind: str = "127.0.0.1"  # the address the vehicles' ports are bound on

    def towards(self, host: str) -> "Ports":
        """The same layout sending to `host`: bound on loopback when that is loopback, else on every interface."""
        return replace(self, host=host, bind="127.0.0.1" if is_loopback(host) else "0.0.0.0")

    @classmethod
    def from_base(cls, base: int, count: int = 10) -> "Ports":
        """`--base-port P`: API clients on P + i and the ground station on P + max(10, count),
        as 14540 + i and 14550; the vehicles bind P + 4030 + i and P + 2 * span + i."""
        span = max(10, count)
        return cls(base + span, base, base + 4030, base + 2 * span)

    def for_instance(self, i: int) -> list[tuple[str, int, int]]:
        """(link name, local port, remote port) of instance i's two links."""
        return [("gcs", self.gcs_local_base + i, self.gcs_remote), ("api", self.api_local_base + i, self.api_remote_base + i)]

    def api_port(self, i: int) -> int:
        """Where instance i's API link sends: the port a MAVSDK client of that vehicle listens on."""
        return self.api_remote_base + i

    def all_ports(self, count: int) -> set[int]:
        """Every port the layout of `count` instances binds or sends to."""
        return {p for i in range(count) for _, local, remote in self.for_instance(i) for p in (local, remote)}

    def check(self, count: int) -> None:
        """Raise ValueError if `count` instances would share a port."""
        used: dict[int, str] = {}
        for i in range(count):
            for name, local, remote in self.for_instance(i):
                for port, what in ((local, f"vehicle {i + 1} {name} link"), (remote, f"{name} clients of vehicle {i + 1}")):
                    if port in used and not (what.startswith("gcs clients") and used[port].startswith("gcs clients")):
                        raise ValueError(f"port {port} is used by both the {used[port]} and the {what}: choose another --base-port")
                    used.setdefault(port, what)


def is_loopback(host: str) -> bool:
    """Whether `host` (an address or "localhost") is this machine's loopback."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
