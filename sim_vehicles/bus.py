"""The zenoh state bus: vehicles and obstacles publish their states and hear each other's.

Key expressions (DESIGN.md):
  utm/vehicle/<id>/state     a vehicle's state, at the control rate
  utm/vehicle/<id>/mission   the local waypoints of the mission a vehicle accepted
  utm/obstacle/<id>/state    a dynamic obstacle's state
  utm/wind/forecast          queryable: the current wind scenario
  utm/alive/<kind>/<id>      liveliness tokens

Payloads are JSON objects with a schema version ``"v": 1``:
  state:    {"v", "kind", "id", "t" (simulated s), "p": [x, y], "vel": [vx, vy], "r", "status",
             "tracked": [[kind, id], ...] (what a vehicle currently tracks)}
  mission:  {"v", "id", "waypoints": [[x, y], ...]}
  forecast: {"v", "rows", "cols", "speeds": [...], "zeta"}
A payload that does not parse or has another version is dropped and counted, never raised.

Default configuration: peer mode, explicit TCP endpoints on loopback, multicast scouting off;
nothing listens on all interfaces unless an endpoint says so. A session in router mode
(``make_config(mode="router")``) joins processes on several hosts.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import zenoh

from sim_vehicles.tracks import Sighting

SCHEMA_VERSION = 1
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def make_config(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer") -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def state_key(kind: str, ident: int) -> str:
    return f"utm/{kind}/{ident}/state"


def encode_state(s: Sighting) -> bytes:
    return json.dumps({
        "v": SCHEMA_VERSION, "kind": s.kind, "id": s.id, "t": round(s.t, 4),
        "p": [round(float(s.position[0]), 4), round(float(s.position[1]), 4)],
        "vel": [round(float(s.velocity[0]), 4), round(float(s.velocity[1]), 4)],
        "r": s.radius, "status": s.status, "tracked": [list(k) for k in s.tracked],
    }).encode()


def decode_state(payload: bytes) -> Sighting | None:
    try:
        d = json.loads(payload)
        if d.get("v") != SCHEMA_VERSION or d["kind"] not in ("vehicle", "obstacle"):
            return None
        tracked = tuple((str(k), int(i)) for k, i in d.get("tracked", []))
        return Sighting(d["kind"], int(d["id"]), float(d["t"]), np.array(d["p"], dtype=float)[:2],
                        np.array(d["vel"], dtype=float)[:2], float(d["r"]), str(d.get("status", "")), tracked)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError):
        return None


class Bus:
    """One zenoh session; callbacks run on zenoh's threads, so keep them short."""

    def __init__(self, config: zenoh.Config) -> None:
        self.session = zenoh.open(config)
        self._publishers: dict[str, Any] = {}
        self._keep: list[Any] = []  # subscribers, tokens, queryables: alive as long as the bus
        self.dropped = 0
        self._lock = threading.Lock()

    def close(self) -> None:
        for entity in self._keep:
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass
        self._keep.clear()
        self.session.close()

    def put(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            # block rather than drop when a subscriber lags: monitoring needs every state
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        pub.put(payload)

    def publish_state(self, s: Sighting) -> None:
        self.put(state_key(s.kind, s.id), encode_state(s))

    def publish_mission(self, ident: int, waypoints: np.ndarray) -> None:
        payload = {"v": SCHEMA_VERSION, "id": ident, "waypoints": np.round(np.asarray(waypoints, dtype=float), 4).tolist()}
        self.put(f"utm/vehicle/{ident}/mission", json.dumps(payload).encode())

    def on_states(self, callback: Callable[[Sighting], None]) -> None:
        def handler(sample: Any) -> None:
            s = decode_state(sample.payload.to_bytes())
            if s is None:
                with self._lock:
                    self.dropped += 1
                return
            callback(s)

        for key in ("utm/vehicle/*/state", "utm/obstacle/*/state"):
            self._keep.append(self.session.declare_subscriber(key, handler))

    def on_missions(self, callback: Callable[[int, np.ndarray], None]) -> None:
        def handler(sample: Any) -> None:
            try:
                d = json.loads(sample.payload.to_bytes())
                if d.get("v") != SCHEMA_VERSION:
                    raise ValueError("schema version")
                points = np.asarray(d["waypoints"], dtype=float).reshape(-1, 2)
                callback(int(d["id"]), points)
            except (ValueError, KeyError, TypeError):
                with self._lock:
                    self.dropped += 1

        self._keep.append(self.session.declare_subscriber("utm/vehicle/*/mission", handler))

    def declare_alive(self, kind: str, ident: int) -> None:
        self._keep.append(self.session.liveliness().declare_token(f"utm/alive/{kind}/{ident}"))

    def on_liveliness(self, callback: Callable[[str, int, bool], None]) -> None:
        def handler(sample: Any) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) == 4 and parts[3].isdigit():
                callback(parts[2], int(parts[3]), sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber("utm/alive/**", handler, history=True))

    def serve_wind_forecast(self, forecast: Callable[[], dict]) -> None:
        def handler(query: Any) -> None:
            query.reply("utm/wind/forecast", json.dumps({"v": SCHEMA_VERSION, **forecast()}).encode())

        self._keep.append(self.session.declare_queryable("utm/wind/forecast", handler))

    def get_wind_forecast(self, timeout: float = 3.0) -> dict | None:
        for reply in self.session.get("utm/wind/forecast", timeout=timeout):
            try:
                d = json.loads(reply.ok.payload.to_bytes())
            except (AttributeError, ValueError, TypeError):
                continue
            if isinstance(d, dict) and d.get("v") == SCHEMA_VERSION:
                return d
        return None
