"""Mission transfers to many vehicles at once: upload, read back, set the current item.

The mission microservice (mavlink.io): an upload sends MISSION_COUNT and answers each
MISSION_REQUEST_INT with its MISSION_ITEM_INT until the vehicle's MISSION_ACK; a read-back sends
MISSION_REQUEST_LIST, then one MISSION_REQUEST_INT per item of the MISSION_COUNT, then the
station's MISSION_ACK. A replan in flight then sets the current item
(MAV_CMD_DO_SET_MISSION_CURRENT) and, after a hold, AUTO.MISSION again (MAV_CMD_DO_SET_MODE).

Each vehicle's transfer is a small state machine (``Transfer``) fed by the station's receiver
thread: a request is answered the moment it is parsed, with no other thread woken in between,
so the transfers of many vehicles overlap round trip for round trip and cost about what one
costs (MAVSDK's MissionTransfer keeps one work item per vehicle the same way). The thread that
waits (``Transfers.wait``) only re-sends what went unanswered for a timeout, up to the retries,
counted again from each answer that moves a transfer on.

This module is the protocol alone: it sends through the function it is given and reads the
messages it is handed; the sockets and the parsing are ``gcs.link``'s.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.mission import same_mission
from utm_protocol import modes

AT_ONCE = 64  # transfers under way together (a thousand at once would only queue in the vehicles' sockets)
Send = Callable[[int, Any], None]  # send(UAV id, message); raises, naming the vehicle, when it cannot reach it


class TransferFailed(Exception):
    """Raised inside a transfer to end it with its reason."""


@dataclass
class MissionJob:
    """What to do with one vehicle's mission, in this order."""

    items: list[Any] | None = None  # MISSION_ITEM_INT messages to upload (None: no upload)
    read_back: bool = True  # download the mission afterwards (and, after an upload, compare it)
    current: int | None = None  # then MAV_CMD_DO_SET_MISSION_CURRENT to this item
    resume: bool = False  # then AUTO.MISSION (after a hold)
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION


@dataclass
class TransferResult:
    error: str | None = None  # None: every step was accepted
    items: list[Any] = field(default_factory=list)  # what was read back
    ended: float = 0.0  # time.perf_counter() when the job ended
    resent: int = 0  # messages sent again after a timeout


class Transfer:
    """One vehicle's job, step by step; ``hear`` (the receiver thread) and ``due`` (the waiting thread) move it on."""

    def __init__(self, uav_id: int, job: MissionJob, encoder: Any, send: Send, timeout: float, retries: int,
                 on_mode: Callable[[int], None] = lambda uav_id: None) -> None:
        self.uav_id, self.job, self.encoder, self._send = uav_id, job, encoder, send
        self.timeout, self.retries, self.on_mode = timeout, retries, on_mode
        self.result = TransferResult()
        self.finished = threading.Event()
        self._lock = threading.Lock()
        self._steps = [s for s, wanted in (("upload", job.items is not None), ("read_back", job.read_back),
                                           ("current", job.current is not None), ("resume", job.resume)) if wanted]
        self._step = ""
        self._last: Any = None  # the message an answer is awaited for
        self._what = ""  # what that message is, for the timeout's reason
        self._deadline = float("inf")  # nothing sent yet: nothing to re-send
        self._tries = 0
        self._expected = 0  # the MISSION_COUNT read back
        self.on_done: Callable[[Transfer], None] = lambda transfer: None
        self.begun = False

    # -- driving ---------------------------------------------------------------------------
    def begin(self) -> None:
        with self._lock:
            self._guarded(self._next_step)

    def hear(self, msg: Any) -> None:
        """A message from this vehicle (the receiver thread)."""
        if self.finished.is_set():
            return
        with self._lock:
            self._guarded(lambda: self._answer(msg))

    def due(self, now: float) -> None:
        """Re-send what went unanswered for a timeout; fail once the retries are spent (the waiting thread)."""
        if self.finished.is_set() or now < self._deadline:
            return
        with self._lock:
            if self.finished.is_set() or now < self._deadline:
                return
            self._tries += 1
            if self._tries > self.retries:
                self._finish(self._timed_out())
                return
            self.result.resent += 1
            self._guarded(lambda: self._transmit(self._last, self._what, fresh=False))

    def _guarded(self, work: Callable[[], None]) -> None:
        try:
            work()
        except TransferFailed as exc:
            self._finish(str(exc))
        except Exception as exc:  # the link cannot send (no heartbeat yet, another network): its reason, never a crash
            self._finish(str(exc) or f"vehicle {self.uav_id}: {exc.__class__.__name__}")

    def _finish(self, error: str | None) -> None:
        if self.finished.is_set():
            return
        self.result.error, self.result.ended = error, time.perf_counter()
        self.finished.set()
        self.on_done(self)

    def _transmit(self, msg: Any, what: str, fresh: bool = True) -> None:
        if fresh:
            self._tries = 0
        self._last, self._what = msg, what
        self._deadline = time.monotonic() + self.timeout
        self._send(self.uav_id, msg)

    def _timed_out(self) -> str:
        if self._step == "upload":
            return f"vehicle {self.uav_id}: mission upload timed out ({len(self.job.items)} items)"
        return f"vehicle {self.uav_id}: no answer to {self._what} after {self.retries + 1} tries"

    # -- the steps -------------------------------------------------------------------------
    def _next_step(self) -> None:
        if not self._steps:
            self._finish(None)
            return
        self._step = self._steps.pop(0)
        e, uav, kind = self.encoder, self.uav_id, self.job.mission_type
        if self._step == "upload":
            self._transmit(e.mission_count_encode(uav, 1, len(self.job.items), kind), "MISSION_COUNT")
        elif self._step == "read_back":
            self.result.items = []
            self._transmit(e.mission_request_list_encode(uav, 1, kind), "MISSION_REQUEST_LIST")
        elif self._step == "current":
            self._command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, self.job.current)
        else:
            self.on_mode(uav)
            self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO, modes.AUTO_MISSION)

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._transmit(self.encoder.command_long_encode(self.uav_id, 1, command, 0, *p), f"command {command}")

    def _answer(self, msg: Any) -> None:
        kind = msg.get_type()
        if self._step in ("current", "resume"):
            if kind == "COMMAND_ACK" and msg.command == self._last.command:
                if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                    what = f"current item {self.job.current}" if self._step == "current" else "mission mode"
                    raise TransferFailed(f"vehicle {self.uav_id}: {what} refused (MAV_RESULT {msg.result})")
                self._next_step()
            return
        if getattr(msg, "mission_type", 0) != self.job.mission_type:
            return
        if self._step == "upload":
            self._upload_answer(kind, msg)
        elif self._step == "read_back":
            self._read_back_answer(kind, msg)

    def _upload_answer(self, kind: str, msg: Any) -> None:
        items = self.job.items
        if kind == "MISSION_ACK":
            if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                results = mavlink.enums["MAV_MISSION_RESULT"]
                name = results[msg.type].name if msg.type in results else msg.type
                raise TransferFailed(f"vehicle {self.uav_id}: mission refused ({name})")
            self._next_step()
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= msg.seq < len(items):
            self._transmit(items[msg.seq], f"MISSION_ITEM_INT {msg.seq}")

    def _read_back_answer(self, kind: str, msg: Any) -> None:
        got = self.result.items
        if kind == "MISSION_COUNT" and self._what == "MISSION_REQUEST_LIST":
            self._expected = msg.count
        elif kind == "MISSION_ITEM_INT" and self._what == f"MISSION_REQUEST_INT {len(got)}" and msg.seq == len(got):
            got.append(msg)
        elif kind == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            raise TransferFailed(f"vehicle {self.uav_id}: mission read-back refused (MAV_MISSION_RESULT {msg.type})")
        else:
            return  # a duplicate, or an answer to a request already answered
        seq, uav, mission_type = len(got), self.uav_id, self.job.mission_type
        if seq < self._expected:
            self._transmit(self.encoder.mission_request_int_encode(uav, 1, seq, mission_type), f"MISSION_REQUEST_INT {seq}")
            return
        self._send(uav, self.encoder.mission_ack_encode(uav, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        if self.job.items is not None and not same_mission(self.job.items, got):
            raise TransferFailed(f"vehicle {uav}: the mission read back differs from the one uploaded")
        self._next_step()


class Transfers:
    """Several vehicles' transfers under way at once: ``start`` each (from any thread), then ``wait``."""

    def __init__(self, encoder: Any, send: Send, attach: Callable[[Transfer], None], detach: Callable[[Transfer], None],
                 timeout: float, retries: int, on_mode: Callable[[int], None] = lambda uav_id: None,
                 at_once: int = AT_ONCE) -> None:
        """`attach(transfer)` has the receiver hand it its vehicle's messages until `detach(transfer)`."""
        self.encoder, self.send, self.attach, self.detach = encoder, send, attach, detach
        self.timeout, self.retries, self.on_mode, self.at_once = timeout, retries, on_mode, at_once
        self.transfers: dict[int, Transfer] = {}
        self._waiting: list[Transfer] = []  # started beyond `at_once`: begun as others end
        self._lock = threading.Lock()
        self._changed = threading.Event()

    def start(self, uav_id: int, job: MissionJob) -> None:
        """Begin `job` on UAV `uav_id` (one transfer per vehicle at a time), or as soon as fewer than `at_once` are under way."""
        transfer = Transfer(uav_id, job, self.encoder, self.send, self.timeout, self.retries, self.on_mode)
        transfer.on_done = self._done
        with self._lock:
            if uav_id in self.transfers and not self.transfers[uav_id].finished.is_set():
                raise ValueError(f"UAV {uav_id} already has a mission transfer under way")
            self.transfers[uav_id] = transfer
            self._waiting.append(transfer)
        self._begin_waiting()

    def _begin_waiting(self) -> None:
        while True:
            with self._lock:
                under_way = sum(1 for t in self.transfers.values() if t.begun and not t.finished.is_set())
                if not self._waiting or under_way >= self.at_once:
                    return
                transfer = self._waiting.pop(0)
                transfer.begun = True
            self.attach(transfer)
            transfer.begin()

    def _done(self, transfer: Transfer) -> None:
        self.detach(transfer)
        self._changed.set()

    def wait(self) -> dict[int, TransferResult]:
        """Every transfer started, to its end: the results by UAV id."""
        while True:
            with self._lock:
                unfinished = [t for t in self.transfers.values() if not t.finished.is_set()]
            if not unfinished:
                return {uav_id: t.result for uav_id, t in self.transfers.items()}
            self._begin_waiting()
            now = time.monotonic()
            for transfer in unfinished:
                transfer.due(now)
            self._changed.wait(min(0.02, self.timeout / 4))
            self._changed.clear()
