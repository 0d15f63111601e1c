"""The zenoh session both sides open, and typed publish/subscribe over the contract's keys.

Default configuration (DESIGN.md): peer mode, explicit TCP endpoints on loopback, multicast
scouting off, so nothing listens on all interfaces unless an endpoint says so. A session in
router mode (``make_config(mode="router")``) joins processes on several hosts.

Secured (``make_config(..., credentials=...)``): every endpoint is ``tls/``, with mutual
authentication against the fleet's CA (``credentials``) and access control by the peer's
certificate (``access``). Listening beyond loopback is refused without credentials.

Subscribers decode every sample strictly (``messages``); a sample that does not decode is
dropped and counted in ``Bus.rejected`` by reason, and a callback that raises is counted too:
neither ever reaches zenoh's thread or the caller. Callbacks run on zenoh's threads, so keep
them short.
"""

from __future__ import annotations

import collections
import json
import threading
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from utm_protocol import keys
from utm_protocol.access import acl_config
from utm_protocol.credentials import Credentials
from utm_protocol.ports import is_loopback
from utm_protocol.messages import (Forecast, MessageError, Mission, State, decode_forecast, decode_mission, decode_state,
                                   encode_forecast, encode_mission, encode_state)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def default_endpoint(credentials: Credentials | None) -> str:
    return DEFAULT_ENDPOINT.replace("tcp/", "tls/") if credentials is not None else DEFAULT_ENDPOINT


def zenoh_error(exc: Exception) -> str:
    """A zenoh error's first sentence, without the Rust source locations it carries."""
    return str(exc).split(" at /")[0].strip()[:300]


def make_config(listen: Sequence[str] = (), connect: Sequence[str] = (), mode: str = "peer",
                credentials: Credentials | None = None) -> zenoh.Config:
    """A session's config; ValueError naming the endpoint when it is not allowed."""
    check_endpoints(listen, connect, credentials is not None)
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    if credentials is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls_config(credentials)))
        config.insert_json5("access_control", json.dumps(acl_config(credentials.members)))
    return config


def tls_config(credentials: Credentials) -> dict:
    """Zenoh's TLS link settings: this member's certificate both ways, peers must show one of the CA's.
    Host names are not checked (the certificate's common name is who a peer is, and access control
    decides what it may do), so one member certificate serves on any host."""
    mine = {"private_key": str(credentials.key), "certificate": str(credentials.certificate)}
    return {"root_ca_certificate": str(credentials.ca), "enable_mtls": True, "verify_name_on_connect": False,
            **{f"listen_{k}": v for k, v in mine.items()}, **{f"connect_{k}": v for k, v in mine.items()}}


def check_endpoints(listen: Sequence[str], connect: Sequence[str], secured: bool) -> None:
    for endpoint in [*listen, *connect]:
        protocol, _, address = endpoint.partition("/")
        if secured and protocol != "tls":
            raise ValueError(f"zenoh endpoint {endpoint!r}: with credentials every endpoint is tls/HOST:PORT")
        if protocol not in ("tcp", "tls"):
            raise ValueError(f"zenoh endpoint {endpoint!r}: tcp/HOST:PORT or tls/HOST:PORT")
    for endpoint in listen:
        if not secured and not is_loopback(endpoint.partition("/")[2].rpartition(":")[0]):
            raise ValueError(f"zenoh endpoint {endpoint!r} listens beyond loopback: that needs credentials "
                             "(--zenoh-tls DIR, made by `gcs keys init`) and a tls/ endpoint")


class Bus:
    """One zenoh session speaking the UTM contract."""

    def __init__(self, config: zenoh.Config) -> None:
        self.session = zenoh.open(config)
        self._publishers: dict[tuple[str, bool], Any] = {}
        self._keep: list[Any] = []  # subscribers, tokens, queryables: alive as long as the bus
        self.rejected: collections.Counter[str] = collections.Counter()  # "<message>: <reason>" -> count
        self._lock = threading.Lock()

    def close(self) -> None:
        for entity in self._keep:
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass
        self._keep.clear()
        self.session.close()

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def _reject(self, what: str, reason: str) -> None:
        with self._lock:
            self.rejected[f"{what}: {reason}"[:160]] += 1

    def _subscribe(self, key: str, what: str, decode: Callable[[bytes], Any], callback: Callable[[Any], None]) -> None:
        def handler(sample: Any) -> None:
            try:
                message = decode(sample.payload.to_bytes())
            except MessageError as exc:
                self._reject(what, str(exc))
                return
            except Exception as exc:  # a decoder's bug: counted, never raised into zenoh's thread
                self._reject(what, f"undecodable ({exc.__class__.__name__})")
                return
            try:
                callback(message)
            except Exception as exc:  # a consumer's bug must not kill zenoh's thread
                self._reject(what, f"handler failed ({exc.__class__.__name__})")

        self._keep.append(self.session.declare_subscriber(key, handler))

    # -- publishing ----------------------------------------------------------------------
    def put(self, key: str, payload: bytes, remote_only: bool = False) -> None:
        """Put `payload` on `key`; `remote_only`: for other sessions only, not this one's own subscribers."""
        pub = self._publishers.get((key, remote_only))
        if pub is None:
            # block rather than drop when a subscriber lags: monitoring needs every state
            pub = self._publishers[(key, remote_only)] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
                allowed_destination=zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY,
            )
        pub.put(payload)

    def publish_state(self, s: State, remote_only: bool = False) -> bytes | None:
        """Put `s` on its key; the payload put, or None for a state that cannot be encoded. `remote_only`:
        not to this session's own subscribers (a fleet hands its own vehicles' states round itself:
        zenoh's delivery within a session costs several times the put)."""
        try:
            payload = encode_state(s)
        except MessageError as exc:  # a non-finite state of our own: never put on the wire
            self._reject("own state", str(exc))
            return None
        self.put(keys.state_key(s.kind, s.id), payload, remote_only)
        return payload

    def publish_mission(self, m: Mission) -> None:
        self.put(keys.mission_key(m.id), encode_mission(m))

    def declare_alive(self, kind: str, ident: int) -> None:
        self._keep.append(self.session.liveliness().declare_token(keys.alive_key(kind, ident)))

    def publish_forecast(self, f: Forecast) -> None:
        self.put(keys.WIND_FORECAST, encode_forecast(f))

    def serve_wind_forecast(self, forecasts: Callable[[], list[Forecast]]) -> None:
        """Answer utm/wind/forecast queries with `forecasts()`: the field in force, then the announced one if any."""
        def handler(query: Any) -> None:
            for f in forecasts():
                query.reply(keys.WIND_FORECAST, encode_forecast(f))

        self._keep.append(self.session.declare_queryable(keys.WIND_FORECAST, handler))

    # -- receiving -----------------------------------------------------------------------
    def on_states(self, callback: Callable[[State], None]) -> None:
        for key in keys.STATE_SUBSCRIPTIONS:
            self._subscribe(key, "state", decode_state, callback)

    def on_missions(self, callback: Callable[[Mission], None]) -> None:
        self._subscribe(keys.MISSION_SUBSCRIPTION, "mission", decode_mission, callback)

    def on_forecasts(self, callback: Callable[[Forecast], None]) -> None:
        """Every forecast put on utm/wind/forecast as it is announced."""
        self._subscribe(keys.WIND_FORECAST, "forecast", decode_forecast, callback)

    def on_liveliness(self, callback: Callable[[str, int, bool], None]) -> None:
        """callback(kind, id, alive) as tokens appear (alive) and vanish (a process gone, its session closed)."""
        def handler(sample: Any) -> None:
            parsed = keys.parse_alive_key(str(sample.key_expr))
            if parsed is None:
                self._reject("liveliness", f"key outside the contract {str(sample.key_expr)[:60]!r}")
                return
            try:
                callback(*parsed, sample.kind == zenoh.SampleKind.PUT)
            except Exception as exc:  # a consumer's bug must not reach zenoh's thread (it prints a traceback)
                self._reject("liveliness", f"handler failed ({exc.__class__.__name__})")

        self._keep.append(self.session.liveliness().declare_subscriber(keys.ALIVE_SUBSCRIPTION, handler, history=True))

    def get_wind(self, timeout: float = 3.0) -> list[Forecast]:
        """The valid answers of the utm/wind/forecast queryable in sequence order (the field in force
        first, then the announced one); empty when none comes."""
        answers = []
        for reply in self.session.get(keys.WIND_FORECAST, timeout=timeout):
            try:
                answers.append(decode_forecast(reply.ok.payload.to_bytes()))
            except MessageError as exc:
                self._reject("forecast", str(exc))
            except AttributeError:  # an error reply
                self._reject("forecast", "error reply")
        unique = {f.seq: f for f in answers}  # several fleet processes answer alike
        return [unique[k] for k in sorted(unique)]

    def get_wind_forecast(self, timeout: float = 3.0) -> Forecast | None:
        """The field in force, as the queryable answers, or None when nothing answers."""
        answers = self.get_wind(timeout)
        return answers[0] if answers else None
