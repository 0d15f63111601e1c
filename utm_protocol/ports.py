"""The UDP port layout of a fleet: PX4 SITL's multi-vehicle convention.

Instance i (system id i + 1 in PX4; here the UAV's id) has two links: the ground-station link,
bound to 18570 + i and sending to 14550 (QGroundControl, `gcs`), and the API link, bound to
14580 + i and sending to 14540 + i (MAVSDK, MAVProxy, offboard tools). ``Ports.from_base(P)``
moves the whole layout so that several fleets can run on one host.

A MAVLink network holds at most 250 vehicles (system ids 1-250; 251-255 are ground stations and
tools by convention). A larger fleet is several networks, each a block of 250 UAV ids with a
ground-station port of its own: UAV k is system ``system_id_of(k)`` on network ``network_of(k)``,
whose station port is ``gcs_port(network)`` (the first network's plus its number). The first block
is PX4's layout unchanged: UAV k is system k, sending to 14550.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, replace

PX4_GCS_PORT = 14550
PX4_API_BASE = 14540
PX4_GCS_LOCAL_BASE = 18570
PX4_API_LOCAL_BASE = 14580
SYSTEMS_PER_NETWORK = 250


def network_of(uav_id: int) -> int:
    """The MAVLink network (0, 1, ...) UAV `uav_id` is on."""
    return (uav_id - 1) // SYSTEMS_PER_NETWORK


def system_id_of(uav_id: int) -> int:
    """UAV `uav_id`'s MAVLink system id on its network (1-250)."""
    return (uav_id - 1) % SYSTEMS_PER_NETWORK + 1


def uav_id_of(network: int, system_id: int) -> int:
    return network * SYSTEMS_PER_NETWORK + system_id


def networks_for(uav_ids) -> int:
    """How many networks a fleet of these UAV ids spans."""
    return network_of(max(uav_ids, default=1)) + 1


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

    def gcs_port(self, network: int = 0) -> int:
        """The ground-station port of a network."""
        return self.gcs_remote + network

    def for_instance(self, i: int, network: int = 0) -> list[tuple[str, int, int]]:
        """(link name, local port, remote port) of instance i's two links (its UAV on `network`)."""
        return [("gcs", self.gcs_local_base + i, self.gcs_port(network)), ("api", self.api_local_base + i, self.api_remote_base + i)]

    def api_port(self, i: int) -> int:
        """Where instance i's API link sends: the port a MAVSDK client of that vehicle listens on."""
        return self.api_remote_base + i

    def all_ports(self, count: int, networks: int = 1) -> set[int]:
        """Every port the layout of `count` instances on `networks` networks binds or sends to."""
        return ({p for i in range(count) for _, local, remote in self.for_instance(i) for p in (local, remote)}
                | {self.gcs_port(n) for n in range(networks)})

    def check(self, count: int, networks: int = 1) -> None:
        """Raise ValueError if `count` instances on `networks` networks would share a port."""
        used: dict[int, str] = {self.gcs_port(n): f"gcs clients of network {n}" for n in range(1, networks)}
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
