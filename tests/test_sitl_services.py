"""The parameter, file-transfer and mission-current services, and a zenoh router between processes."""

from __future__ import annotations

import pytest

import struct
import subprocess
import sys
import time

import zenoh
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import MavlinkClient
from utm_protocol.bus import make_config
from utm_protocol.messages import decode_state
from sim_vehicles.params import INT32, pack, unpack
from tests.helpers.paths import ROOT, SCENARIOS
from tests.helpers.processes import Sitl, free_port
from tests.helpers.mavlink import frame_of
from tests.helpers.mavlink import items_for, wait_for

pytestmark = pytest.mark.fleet

SMALL = SCENARIOS / "small.toml"


def collect(client: MavlinkClient, kind: str) -> list:
    got: list = []
    client.on_message(lambda sysid, m: got.append(m) if m.get_type() == kind else None)
    return got


def test_parameters_list_read_set_with_px4_int32_packing(sitl):
    fleet = sitl(SMALL, "--no-obstacles", speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([2], timeout=20)
        values = collect(client, "PARAM_VALUE")
        client.send(2, client.encoder.param_request_list_encode(2, 1))
        wait_for(lambda: len({v.param_id for v in values}) >= 6, 10, "the parameter list")
        params = {v.param_id: v for v in values}
        assert params["MAV_SYS_ID"].param_type == INT32 and unpack(INT32, params["MAV_SYS_ID"].param_value) == 2
        assert params["MPC_XY_CRUISE"].param_value == 1.0 and params["MAV_SYS_ID"].param_count == len(params)
        values.clear()
        client.send(2, client.encoder.param_set_encode(2, 1, b"UTM_AVOIDER", pack(INT32, 2), INT32))
        wait_for(lambda: any(v.param_id == "UTM_AVOIDER" for v in values), 10, "the PARAM_SET echo")
        assert unpack(INT32, [v for v in values if v.param_id == "UTM_AVOIDER"][-1].param_value) == 2
        values.clear()
        client.send(2, client.encoder.param_set_encode(2, 1, b"MAV_SYS_ID", pack(INT32, 9), INT32))  # read-only
        client.send(2, client.encoder.param_request_read_encode(2, 1, b"", params["MPC_XY_CRUISE"].param_index))
        wait_for(lambda: {"MAV_SYS_ID", "MPC_XY_CRUISE"} <= {v.param_id for v in values}, 10, "the answers")
        assert unpack(INT32, [v for v in values if v.param_id == "MAV_SYS_ID"][-1].param_value) == 2


def test_file_transfer_is_refused_with_a_nak(sitl):
    fleet = sitl(SMALL, "--no-obstacles", speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        answers = collect(client, "FILE_TRANSFER_PROTOCOL")
        request = struct.pack("<HBBBBBBI", 41, 0, 4, 6, 0, 0, 0, 0) + b"@PARAM/param.pck"  # OpenFileRO
        client.send(1, client.encoder.file_transfer_protocol_encode(0, 1, 1, list(request.ljust(251, b"\0"))))
        wait_for(lambda: answers, 10, "the FTP answer")
        seq, _, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(answers[0].payload))
        assert (seq, opcode, req_opcode) == (42, 129, 4)  # NAK to OpenFileRO


def test_set_current_and_mission_current_fields(sitl):
    fleet = sitl(SMALL, "--no-obstacles", speedup=5.0)
    with MavlinkClient(fleet.gcs_port) as client:
        client.wait_heartbeats([1], timeout=20)
        client.upload_mission(1, items_for(client, 1, frame_of(SMALL), [(1.0, 1.0), (2.0, 2.0), (3.0, 1.0)]))
        wait_for(lambda: client.vehicles[1].mission_total == 3, 10, "MISSION_CURRENT with the new total")
        assert client.vehicles[1].mission_state == mavlink.MISSION_STATE_NOT_STARTED
        assert client.command(1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: client.vehicles[1].mission_seq == 2, 10, "current item 2")
        assert client.command(1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 7) == mavlink.MAV_RESULT_DENIED


def test_vehicles_join_through_a_zenoh_router():
    router_endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "sim_vehicles", "router", "--listen", router_endpoint],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    epoch = str(time.time())
    fleets: list[Sitl] = []
    session = None
    try:
        assert "router listening" in router.stdout.readline()
        for uav in ("1", "3"):
            fleets.append(Sitl(SMALL, "--only", uav, "--no-obstacles", "--epoch", epoch, "--zenoh-connect", router_endpoint, speedup=5.0))
        seen: dict[int, object] = {}
        session = zenoh.open(make_config([], [router_endpoint]))
        sub = session.declare_subscriber("utm/vehicle/*/state", lambda s: seen.__setitem__(decode_state(s.payload.to_bytes()).id, decode_state(s.payload.to_bytes())))
        wait_for(lambda: 1 in seen and ("vehicle", 3) in seen[1].tracked, 30, "vehicle 1 tracking vehicle 3 via the router")
        sub.undeclare()
    finally:
        if session is not None:
            session.close()
        for f in fleets:
            f.stop()
        router.terminate()
        router.wait(timeout=10)


def test_setting_utm_avoider_swaps_the_vehicles_avoider():
    from gcs.sitl import free_layout, free_tcp_port
    from planner.scenario import load_scenario
    from sim_vehicles.fleet import Fleet, FleetOptions
    from utm_protocol.ports import Ports

    fleet = Fleet(load_scenario(SMALL), FleetOptions(ports=Ports.from_base(free_layout(3), 3), listen=[f"tcp/127.0.0.1:{free_tcp_port()}"],
                                                     serve_forecast=False))
    try:
        endpoint, vehicle = fleet.endpoints[1], fleet.vehicles[1]
        assert vehicle.avoider.name == "drl"  # the default
        endpoint.params.set("UTM_AVOIDER", pack(INT32, 2), INT32)
        assert vehicle.avoider.name == "safe"
        endpoint.params.set("UTM_AVOIDER", pack(INT32, 0), INT32)
        assert vehicle.avoider.name == "straight"
    finally:
        fleet.close()
