"""A vehicle's UDP link: telemetry of one tick batched into datagrams of whole MAVLink packets."""

from __future__ import annotations

import socket
import time

from sim_vehicles.link import MAX_DATAGRAM, UdpLink, mavlink


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


def test_a_batch_goes_as_few_datagrams_of_whole_packets_in_order():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        link = UdpLink("gcs", "127.0.0.1", 0, station.getsockname()[1], system_id=7)
        try:
            station.setblocking(False)
            link.start_batch()
            for i in range(3):
                link.send(link.mav.attitude_encode(i, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))
            assert _drain(station) == []  # held until the flush
            link.flush()
            small = _drain(station)
            link.start_batch()
            for i in range(3, 60):  # more than one datagram holds: full ones go as they fill
                link.send(link.mav.attitude_encode(i, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))
            link.flush()
            link.send(link.mav.heartbeat_encode(2, 12, 0, 0, 3))  # outside a batch: at once, alone
            datagrams = small + _drain(station)
        finally:
            link.close()
    assert len(small) == 1
    assert 2 < len(datagrams) < 20 and all(len(d) <= MAX_DATAGRAM for d in datagrams)
    parser = mavlink.MAVLink(None)
    messages = [m for d in datagrams for m in parser.parse_buffer(d) or []]  # each datagram parses on its own
    assert [m.time_boot_ms for m in messages[:-1]] == list(range(60))
    assert messages[-1].get_type() == "HEARTBEAT" and len(mavlink.MAVLink(None).parse_buffer(datagrams[-1])) == 1  # alone
    assert link.sent == 61 and link.datagrams == len(datagrams)


def test_a_frame_cut_short_does_not_swallow_the_next_datagram():
    """Two bytes, a MAVLink 2 header promising 255 payload bytes, then the station's heartbeat:
    the heartbeat is heard at once (pymavlink alone takes it, and 12 more, as the rest of that frame)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        link = UdpLink("gcs", "127.0.0.1", 0, station.getsockname()[1], system_id=7)
        try:
            encoder = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            station.sendto(b"\xfd\xff", link.sock.getsockname())
            station.sendto(encoder.heartbeat_encode(6, 8, 0, 0, 4).pack(encoder), link.sock.getsockname())
            heard = []
            for _ in range(100):
                heard += link.receive()
                if heard:
                    break
                time.sleep(0.01)
            station_address = station.getsockname()
        finally:
            link.close()
    assert [m.get_type() for m in heard] == ["HEARTBEAT"]
    assert link.remote == station_address
