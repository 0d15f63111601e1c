"""The versioned payloads of the UTM bus, with their encoders and strict decoders.

Every payload is a JSON object carrying the schema version ``"v": 1``:

  state:    {"v", "kind": "vehicle"|"obstacle", "id", "t" (simulated s), "p": [x, y] (local m),
             "vel": [vx, vy] (m/s), "r" (m), "status", "tracked": [[kind, id], ...]}
  mission:  {"v", "id", "waypoints": [[x, y], ...]}
  forecast: {"v", "scenario", "bounds": [x_min, x_max, y_min, y_max], "rows", "cols", "zeta",
             "seq" (0 for the first field, +1 per update), "t_effective" (simulated s it takes effect),
             "speeds": [rows * cols region speeds, row-major from the south-west]}

A forecast is put on ``utm/wind/forecast`` when it is announced (ahead of taking effect), and the
queryable of that key answers with the field in force and, when one is announced, the next.

Whatever comes from the network is untrusted. A decoder accepts a payload only when it is a
JSON object of the known version whose fields all have the right type and shape and every number
is finite (NaN and Infinity literals included); anything else raises ``MessageError`` naming the
field, which the bus counts and drops. Unknown extra fields are ignored (room to grow within v1).
No payload is expensive: its size is checked against its kind's bound, and its nesting depth,
before anything parses it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

SCHEMA_VERSION = 1
MAX_ID = 2**31 - 1
MAX_TRACKED = 1024
MAX_WAYPOINTS = 10_000
MAX_REGIONS = 100_000  # a forecast's rows x cols (a scenario's grid is bounded alike)
MAX_DEPTH = 8  # JSON nesting: the deepest payload of the contract is 3 ([[kind, id], ...] in an object)
MAX_STATE_BYTES = 64 * 1024  # MAX_TRACKED pairs fit in about 30 KiB
MAX_MISSION_BYTES = 1024 * 1024
MAX_FORECAST_BYTES = 4 * 1024 * 1024  # MAX_REGIONS speeds of up to 6 decimals


class VehicleStatus(str, Enum):
    """What a vehicle is doing, as its state says."""

    IDLE = "idle"  # on the ground, disarmed
    ARMED = "armed"  # armed, holding position
    FLYING = "flying"  # following the mission
    DONE = "done"  # mission complete, holding at its last waypoint
    CRASHED = "crashed"


OBSTACLE_STATUSES = ("waiting", "moving", "done")
STATUSES = {"vehicle": tuple(s.value for s in VehicleStatus), "obstacle": OBSTACLE_STATUSES}


class MessageError(ValueError):
    """A payload that is not a valid message of the contract; the text says which field and why."""


@dataclass(frozen=True)
class State:
    """One published state: who, when (simulated s), where, how fast, how big."""

    kind: str  # "vehicle" or "obstacle"
    id: int
    t: float
    position: np.ndarray
    velocity: np.ndarray
    radius: float
    status: str = ""
    tracked: tuple[tuple[str, int], ...] = ()  # what this object itself tracks (vehicles only)


@dataclass(frozen=True)
class Mission:
    """The local waypoints of the mission a vehicle accepted."""

    id: int
    waypoints: np.ndarray  # (N, 2)


@dataclass(frozen=True)
class Forecast:
    """The wind field in force: one speed per region of the scenario's rows x cols grid."""

    scenario: str
    bounds: tuple[float, float, float, float]
    rows: int
    cols: int
    zeta: float
    speeds: np.ndarray  # (rows * cols,)
    seq: int = 0  # 0 for the first field, one more per update
    t_effective: float = 0.0  # simulated seconds at which it takes effect


MAX_SPEED_MPS = 100.0  # no vehicle or obstacle of this system flies faster: a state claiming more is implausible


def implausible(s: State, now: float, ahead: float) -> str | None:
    """Why a well-formed state cannot be believed by a consumer whose clock reads `now` (simulated s),
    or None: a time more than `ahead` seconds in its future, or a speed no vehicle has."""
    if s.t > now + ahead:
        return f"t = {s.t:.1f} s is ahead of the receiver's {now:.1f} s"
    speed = math.hypot(float(s.velocity[0]), float(s.velocity[1]))
    if speed > MAX_SPEED_MPS:
        return f"speed {speed:.0f} m/s"
    return None


# -- field checks ------------------------------------------------------------------------------
def _reject_constant(name: str) -> float:
    raise MessageError(f"non-finite number {name}")


def _depth(payload: bytes) -> int:
    """The deepest nesting of brackets and braces in `payload` (those inside strings counted too: the
    contract's strings are short words, so this only ever overstates)."""
    codes = np.frombuffer(payload, dtype=np.uint8)
    steps = np.isin(codes, (91, 123)).astype(np.int32) - np.isin(codes, (93, 125))
    return int(np.cumsum(steps).max(initial=0))


def _sized(payload: bytes, limit: int) -> None:
    """MessageError when `payload` is not bytes of at most `limit`."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > limit:
        raise MessageError(f"payload of {len(payload)} bytes is over the {limit} this message may have")


def _bounded(payload: bytes, limit: int) -> bytes:
    """`payload` as bytes, or MessageError when it is larger than `limit` or nested deeper than ``MAX_DEPTH``."""
    _sized(payload, limit)
    payload = bytes(payload)
    if _depth(payload) > MAX_DEPTH:
        raise MessageError(f"payload nested deeper than {MAX_DEPTH} levels")
    return payload


def _object(payload: bytes, limit: int) -> dict:
    payload = _bounded(payload, limit)
    try:
        data = json.loads(payload, parse_constant=_reject_constant)
    except MessageError:
        raise
    except (ValueError, TypeError, RecursionError) as exc:
        raise MessageError(f"not JSON ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise MessageError(f"not a JSON object but {type(data).__name__}")
    version = data.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise MessageError(f"unknown schema version {version!r} (this side speaks {SCHEMA_VERSION})")
    return data


def _field(data: dict, name: str) -> Any:
    if name not in data:
        raise MessageError(f"field '{name}' is missing")
    return data[name]


def _number(value: Any, name: str, minimum: float = -math.inf, maximum: float = math.inf) -> float:
    if type(value) not in (int, float):
        raise MessageError(f"field '{name}' must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise MessageError(f"field '{name}' is not finite")
    if not minimum <= number <= maximum:
        raise MessageError(f"field '{name}' = {number:g} is outside [{minimum:g}, {maximum:g}]")
    return number


def _integer(value: Any, name: str, minimum: int = 0, maximum: int = MAX_ID) -> int:
    if type(value) is not int:
        raise MessageError(f"field '{name}' must be an integer, got {type(value).__name__}")
    if not minimum <= value <= maximum:
        raise MessageError(f"field '{name}' = {value} is outside [{minimum}, {maximum}]")
    return value


def _vector(value: Any, name: str, size: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != size:
        raise MessageError(f"field '{name}' must be a list of {size} numbers")
    return np.array([_number(x, name) for x in value], dtype=float)


def _choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise MessageError(f"field '{name}' must be one of {', '.join(choices)}, got {value!r}"[:200])
    return value


def _dumps(data: dict) -> bytes:
    try:
        return json.dumps(data, allow_nan=False, separators=(",", ":")).encode()
    except ValueError as exc:
        raise MessageError(f"cannot encode: {exc}") from None


# -- state ----------------------------------------------------------------------------------------
_QUOTED = {text: json.dumps(text) for text in ("vehicle", "obstacle", *STATUSES["vehicle"], *STATUSES["obstacle"])}


def _quoted(text: str) -> str:
    """`text` as a JSON string (the contract's few words looked up, anything else escaped)."""
    return _QUOTED.get(text) or json.dumps(str(text))


def encode_state(s: State) -> bytes:
    """The state's payload, written directly: every vehicle puts one at the control rate, and the generic
    encoder was a tenth of a fleet's step. Numbers are rounded to 4 decimals (``:.4f`` gives the digits of
    ``round(x, 4)``), the radius is kept whole."""
    t, x, y, vx, vy, r = (float(s.t), float(s.position[0]), float(s.position[1]), float(s.velocity[0]), float(s.velocity[1]),
                          float(s.radius))
    if not all(map(math.isfinite, (t, x, y, vx, vy, r))):
        raise MessageError(f"cannot encode: a non-finite number in the state of {s.kind} {s.id}")
    try:
        tracked = msgspec.json.encode(s.tracked).decode()
    except (TypeError, msgspec.EncodeError):  # ids of another integer type
        tracked = json.dumps([[str(kind), int(ident)] for kind, ident in s.tracked], separators=(",", ":"))
    return (f'{{"v":{SCHEMA_VERSION},"kind":{_quoted(s.kind)},"id":{int(s.id)},"t":{t:.4f},"p":[{x:.4f},{y:.4f}],'
            f'"vel":[{vx:.4f},{vy:.4f}],"r":{r!r},"status":{_quoted(s.status)},"tracked":{tracked}}}').encode()


def _decode_state_checked(payload: bytes) -> State:
    """The state in `payload`, every field checked in Python: the definition of a valid state, and the
    reason named when it is not."""
    d = _object(payload, MAX_STATE_BYTES)
    kind = _choice(_field(d, "kind"), "kind", ("vehicle", "obstacle"))
    tracked_raw = d.get("tracked", [])
    if not isinstance(tracked_raw, list) or len(tracked_raw) > MAX_TRACKED:
        raise MessageError(f"field 'tracked' must be a list of at most {MAX_TRACKED} [kind, id] pairs")
    tracked = []
    for pair in tracked_raw:
        if not isinstance(pair, list) or len(pair) != 2:
            raise MessageError("field 'tracked' must hold [kind, id] pairs")
        tracked.append((_choice(pair[0], "tracked", ("vehicle", "obstacle")), _integer(pair[1], "tracked")))
    return State(
        kind, _integer(_field(d, "id"), "id"), _number(_field(d, "t"), "t", 0.0),
        _vector(_field(d, "p"), "p", 2), _vector(_field(d, "vel"), "vel", 2),
        _number(_field(d, "r"), "r", 0.0, 1000.0), _choice(d.get("status", ""), "status", STATUSES[kind]), tuple(tracked),
    )


Kind = Literal["vehicle", "obstacle"]


class _StateWire(msgspec.Struct):
    """A state payload as msgspec decodes it in one compiled pass: the types and ranges of
    ``_decode_state_checked``, which stays the definition (finiteness and the status are checked after)."""

    v: int
    kind: Kind
    id: Annotated[int, msgspec.Meta(ge=0, le=MAX_ID)]
    t: Annotated[float, msgspec.Meta(ge=0.0)]
    p: tuple[float, float]
    vel: tuple[float, float]
    r: Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)]
    status: str
    tracked: Annotated[list[tuple[Kind, Annotated[int, msgspec.Meta(ge=0, le=MAX_ID)]]], msgspec.Meta(max_length=MAX_TRACKED)] = []


_STATE_DECODER = msgspec.json.Decoder(_StateWire)


def decode_state(payload: bytes) -> State:
    """The state in `payload`, or MessageError naming what is wrong. Every fleet process decodes every
    state at the control rate, so the compiled decoder goes first; what it does not accept goes through
    ``_decode_state_checked``, which accepts it or says why not (it accepts everything the fast one does)."""
    _sized(payload, MAX_STATE_BYTES)  # before msgspec too: a huge payload is refused unparsed
    try:
        w = _STATE_DECODER.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError, RecursionError, TypeError):  # deep nesting in a field it skips
        return _decode_state_checked(payload)
    numbers = (w.t, *w.p, *w.vel)
    if w.v != SCHEMA_VERSION or w.status not in STATUSES[w.kind] or not all(map(math.isfinite, numbers)):
        return _decode_state_checked(payload)
    return State(w.kind, w.id, w.t, np.array(w.p), np.array(w.vel), w.r, w.status, tuple(w.tracked))


# -- mission -----------------------------------------------------------------------------------
def encode_mission(m: Mission) -> bytes:
    points = np.round(np.asarray(m.waypoints, dtype=float).reshape(-1, 2), 4).tolist()
    return _dumps({"v": SCHEMA_VERSION, "id": int(m.id), "waypoints": points})


def decode_mission(payload: bytes) -> Mission:
    d = _object(payload, MAX_MISSION_BYTES)
    raw = _field(d, "waypoints")
    if not isinstance(raw, list) or len(raw) > MAX_WAYPOINTS:
        raise MessageError(f"field 'waypoints' must be a list of at most {MAX_WAYPOINTS} [x, y] points")
    points = np.array([_vector(p, "waypoints", 2) for p in raw], dtype=float).reshape(-1, 2)
    return Mission(_integer(_field(d, "id"), "id"), points)


# -- wind forecast -----------------------------------------------------------------------------
def encode_forecast(f: Forecast) -> bytes:
    return _dumps({
        "v": SCHEMA_VERSION, "scenario": f.scenario, "bounds": [float(b) for b in f.bounds], "rows": int(f.rows),
        "cols": int(f.cols), "zeta": float(f.zeta), "seq": int(f.seq), "t_effective": round(float(f.t_effective), 4),
        "speeds": np.asarray(f.speeds, dtype=float).round(6).tolist(),
    })


def decode_forecast(payload: bytes) -> Forecast:
    d = _object(payload, MAX_FORECAST_BYTES)
    rows = _integer(_field(d, "rows"), "rows", 1, MAX_REGIONS)
    cols = _integer(_field(d, "cols"), "cols", 1, MAX_REGIONS)
    if rows * cols > MAX_REGIONS:
        raise MessageError(f"fields 'rows' x 'cols' = {rows * cols} regions, over {MAX_REGIONS}")
    raw = _field(d, "speeds")
    if not isinstance(raw, list) or len(raw) != rows * cols:
        raise MessageError(f"field 'speeds' must be a list of rows x cols = {rows * cols} numbers")
    speeds = np.array([_number(x, "speeds", 0.0) for x in raw], dtype=float)
    name = _field(d, "scenario")
    if not isinstance(name, str) or len(name) > 200:
        raise MessageError("field 'scenario' must be a string of at most 200 characters")
    bounds = tuple(_vector(_field(d, "bounds"), "bounds", 4).tolist())
    if not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
        raise MessageError("field 'bounds' must be [x_min, x_max, y_min, y_max] with min < max")
    return Forecast(name, bounds, rows, cols, _number(_field(d, "zeta"), "zeta", 0.0), speeds,
                    _integer(_field(d, "seq"), "seq"), _number(_field(d, "t_effective"), "t_effective", 0.0))
