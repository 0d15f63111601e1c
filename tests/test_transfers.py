"""Mission transfers to several vehicles at once (gcs.transfers) against the vehicles' own mission
service (sim_vehicles.mission), over packed MAVLink 2 bytes, with datagrams lost on the way."""

from __future__ import annotations

import os
import random
import threading
import time
from collections.abc import Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.transfers import MissionJob, Transfer, Transfers  # noqa: E402
from sim_vehicles.mission import MissionServer  # noqa: E402

FRAME, WAYPOINT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT


class ScriptedFleet:
    """Vehicles 1..n, each the real MissionServer behind its own parser, answering COMMAND_LONG with an
    ACK; a pump thread carries the datagrams both ways and drops those `lose(k)` picks (k counts them)."""

    def __init__(self, count: int, lose: Callable[[int], bool] = lambda k: False, refuse: set[int] = frozenset(),
                 silent: set[int] = frozenset(), alter_read_back: set[int] = frozenset()) -> None:
        self.station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.station_parser = mavlink.MAVLink(None)
        self.vehicles = {}
        for uav in range(1, count + 1):
            mav = mavlink.MAVLink(None, srcSystem=uav, srcComponent=1)
            refused = uav in refuse
            server = MissionServer(mav, lambda item, refused=refused: mavlink.MAV_MISSION_INVALID_PARAM5_X if refused else None)
            self.vehicles[uav] = (mav, mavlink.MAVLink(None), server)
        self.lose, self.silent, self.alter_read_back = lose, silent, alter_read_back
        self.commands: list[tuple[int, int, float]] = []  # (UAV, command, param1) as received
        self.datagrams = self.dropped = 0
        self.attached: dict[int, Transfer] = {}
        self.most_attached = 0
        self._queue: list[tuple[int, bytes, bool]] = []  # (UAV, bytes, towards the vehicle)
        self._lock = threading.Condition()
        self._running = True
        self._pump = threading.Thread(target=self._carry, daemon=True)
        self._pump.start()

    def send(self, uav: int, msg) -> None:
        if uav not in self.vehicles:
            raise RuntimeError(f"vehicle {uav}: no heartbeat heard yet")
        msg.target_system = uav
        with self._lock:
            self._queue.append((uav, msg.pack(self.station), True))
            self._lock.notify()

    def transfers(self, timeout: float = 0.05, retries: int = 4) -> Transfers:
        return Transfers(self.station, self.send, self._attach, lambda t: self.attached.pop(t.uav_id, None), timeout, retries)

    def _attach(self, transfer: Transfer) -> None:
        self.attached[transfer.uav_id] = transfer
        self.most_attached = max(self.most_attached, len(self.attached))

    def plan(self, uav: int) -> list:
        return self.vehicles[uav][2].mission

    def close(self) -> None:
        self._running = False
        with self._lock:
            self._lock.notify()
        self._pump.join(timeout=2)

    def _carry(self) -> None:
        while self._running:
            with self._lock:
                while self._running and not self._queue:
                    self._lock.wait(0.05)
                batch, self._queue = self._queue, []
            for uav, data, to_vehicle in batch:
                self.datagrams += 1
                if self.lose(self.datagrams):
                    self.dropped += 1
                elif to_vehicle:
                    self._at_vehicle(uav, data)
                else:
                    for msg in self.station_parser.parse_buffer(data) or []:
                        transfer = self.attached.get(uav)
                        if transfer is not None:
                            transfer.hear(msg)

    def _at_vehicle(self, uav: int, data: bytes) -> None:
        mav, parser, server = self.vehicles[uav]
        if uav in self.silent:
            return
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG":
                self.commands.append((uav, msg.command, msg.param1))
                replies = [mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_ACCEPTED)]
            else:
                replies = server.handle(msg, None, time.monotonic())
            for reply in replies:
                if reply.get_type() == "MISSION_ITEM_INT" and uav in self.alter_read_back:
                    reply.x += 1
                with self._lock:
                    self._queue.append((uav, reply.pack(mav), False))
                    self._lock.notify()


def items_for(uav: int, count: int, station) -> list:
    return [station.mission_item_int_encode(uav, 1, seq, FRAME, WAYPOINT, 0, 1, 0.0, 1.0, 0.0, float("nan"),
                                            473977420 + 100 * seq + uav, 85455940 + 50 * seq, 20.0, 0) for seq in range(count)]


@pytest.fixture
def scripted():
    made: list[ScriptedFleet] = []

    def make(*args, **kwargs) -> ScriptedFleet:
        made.append(ScriptedFleet(*args, **kwargs))
        return made[-1]

    yield make
    for fleet in made:
        fleet.close()


def run(fleet: ScriptedFleet, jobs: dict[int, MissionJob], **kwargs):
    transfers = fleet.transfers(**kwargs)
    for uav, job in jobs.items():
        transfers.start(uav, job)
    return transfers.wait()


def test_many_vehicles_are_uploaded_read_back_and_set_to_fly_on_at_once(scripted):
    fleet = scripted(6)
    jobs = {uav: MissionJob(items_for(uav, 3 + uav, fleet.station), current=1) for uav in fleet.vehicles}
    results = run(fleet, jobs)
    for uav, job in jobs.items():
        assert results[uav].error is None
        assert [(i.seq, i.x, i.y) for i in fleet.plan(uav)] == [(i.seq, i.x, i.y) for i in job.items]
        assert [(m.seq, m.x, m.y) for m in results[uav].items] == [(i.seq, i.x, i.y) for i in job.items]
    assert sorted(fleet.commands) == [(uav, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0) for uav in sorted(jobs)]
    assert not fleet.attached  # every transfer let go of its vehicle


def test_lost_datagrams_are_sent_again_until_every_transfer_completes(scripted):
    draw = random.Random(3)
    fleet = scripted(4, lose=lambda k: draw.random() < 0.25)  # a quarter of everything, both ways
    jobs = {uav: MissionJob(items_for(uav, 8, fleet.station), current=1, resume=True) for uav in fleet.vehicles}
    results = run(fleet, jobs, timeout=0.03, retries=20)  # 21 losses in a row: about 1 in 10^7
    assert fleet.dropped > 10
    assert sum(r.resent for r in results.values()) > 0  # the losses were made good by sending again
    for uav, job in jobs.items():
        assert results[uav].error is None, results[uav].error
        assert [(i.x, i.y) for i in fleet.plan(uav)] == [(i.x, i.y) for i in job.items]
    modes = [c for c in fleet.commands if c[1] == mavlink.MAV_CMD_DO_SET_MODE]
    assert {uav for uav, _, _ in modes} == set(jobs)  # after a hold: AUTO.MISSION again


def test_a_refusal_or_a_silent_vehicle_fails_that_transfer_alone_with_its_reason(scripted):
    fleet = scripted(4, refuse={2}, silent={3})
    jobs = {uav: MissionJob(items_for(uav, 5, fleet.station), current=1) for uav in fleet.vehicles}
    began = time.monotonic()
    results = run(fleet, jobs, timeout=0.05, retries=3)
    assert time.monotonic() - began < 2.0  # (retries + 1) timeouts for the silent one, not more
    assert results[2].error == "vehicle 2: mission refused (MAV_MISSION_INVALID_PARAM5_X)"
    assert results[3].error == "vehicle 3: mission upload timed out (5 items)"
    assert results[3].resent == 3  # MISSION_COUNT once, then once per retry
    assert results[1].error is None and results[4].error is None
    assert fleet.plan(2) == [] and fleet.plan(3) == []  # nothing half-stored
    assert {uav for uav, _, _ in fleet.commands} == {1, 4}  # no current item set where the upload failed


def test_a_mission_read_back_different_from_the_upload_is_an_error(scripted):
    fleet = scripted(2, alter_read_back={1})
    results = run(fleet, {uav: MissionJob(items_for(uav, 4, fleet.station), current=1) for uav in fleet.vehicles})
    assert results[1].error == "vehicle 1: the mission read back differs from the one uploaded"
    assert results[2].error is None
    assert [uav for uav, _, _ in fleet.commands] == [2]


def test_a_vehicle_never_heard_of_fails_at_once_and_more_transfers_than_at_once_all_run(scripted):
    fleet = scripted(5)
    transfers = fleet.transfers()
    transfers.at_once = 2
    for uav in (1, 2, 3, 4, 5, 9):
        transfers.start(uav, MissionJob(items_for(uav, 3, fleet.station)))
    results = transfers.wait()
    assert results[9].error == "vehicle 9: no heartbeat heard yet"
    assert all(results[uav].error is None for uav in (1, 2, 3, 4, 5))
    assert fleet.most_attached == 2


def test_one_transfer_per_vehicle_at_a_time(scripted):
    fleet = scripted(1, silent={1})
    transfers = fleet.transfers(timeout=0.05, retries=1)
    transfers.start(1, MissionJob(items_for(1, 3, fleet.station)))
    with pytest.raises(ValueError, match="UAV 1 already has a mission transfer under way"):
        transfers.start(1, MissionJob(items_for(1, 3, fleet.station)))
    assert "timed out" in transfers.wait()[1].error
