"""The live traffic map in the browser (issue: live map): a Bokeh server on 127.0.0.1.

Why Bokeh: its server keeps each page's data in ``ColumnDataSource`` columns and sends a change
over its WebSocket as binary arrays, a whole column replaced or only new rows appended
(``stream``), so a frame of 250 UAVs is a few kilobytes and a trail costs only its new points;
and BokehJS is served from the installed package, so the page loads nothing from the internet.
The page draws on a 2-D canvas, not WebGL: without a GPU a browser renders WebGL in software, and
a page of 250 UAVs then draws 10-15 frames a second against 49 on the canvas (``bench/livemap.py``,
headless Chromium on this project's 2-core CI machine).

Each page polls its ``FrameSource`` (``gcs.mapview``) every ``UPDATE_S`` and draws: the wind
regions coloured by speed (regions above zeta hatched and outlined), the static obstacles, every
UAV's start, goal, plan (dashed), superseded plans (dotted) and flown trail (dots) in its colour,
its position and heading (the marker's shape says its status), the dynamic obstacles, and for
a selected UAV (tap it, or choose it) its sensing range and the objects it tracks. A slider steps
through the wind snapshots of the flight; the events list grows as they happen.

The map serves the station's own process, so no page load may cost it much: at most ``MAX_PAGES``
pages are open at once and ``PAGE_BUILDS`` allows a burst of new ones then a few a minute (a page
beyond either gets a one-line refusal, cheap to build); a page never opened is dropped within
seconds. Every answer carries ``X-Frame-Options: DENY`` and a content security policy (no other
site may frame the map), and a request whose ``Host`` is not the map's own address is refused
(DNS rebinding).
"""

from __future__ import annotations

import asyncio
import html
import logging
import math
import threading
import time

import numpy as np

from gcs.mapview import STATUSES, FlightFrame, FrameSource
from planner.colours import OBSTACLE_COLOUR, STRONG_WIND_COLOUR, wind_palette
from planner.exits import CliError

UPDATE_S = 0.25  # wall seconds between two frames of a page
TRAIL_SPACING_M = 1.5  # a flown trail gets a point once the UAV has moved this far from the last one
EVENTS_SHOWN = 14
DEFAULT_PORT = 5006  # Bokeh's own default
MARKERS = dict(zip(STATUSES, ("circle", "triangle", "diamond", "circle_dot", "x", "circle_x")))
MAX_PAGES = 8  # pages open at once
PAGE_BUILDS = (8.0, 10.0 / 60.0)  # new pages: a burst of 8, then 10 a minute
UNUSED_PAGE_MS = 3000  # a page whose browser never connects is dropped after this
# what the page itself needs: BokehJS from this server, its inline script and styles, its WebSocket back
POLICY = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval'; style-src 'self' 'unsafe-inline'; "
          "img-src 'self' data: blob:; connect-src 'self' ws: wss:; frame-ancestors 'none'")


class MapError(CliError):
    """The map cannot be served (its port is taken)."""


class MapPage:
    """One browser page: its document's models, updated from the source every ``UPDATE_S``."""

    def __init__(self, doc, source: FrameSource, backend: str = "canvas") -> None:
        from bokeh.layouts import column, row
        from bokeh.models import ColorBar, ColumnDataSource, CheckboxGroup, Div, HoverTool, LinearColorMapper, Select, Slider
        from bokeh.plotting import figure

        self.source, self.world = source, source.world
        w = self.world
        x0, x1, y0, y1 = w.bounds
        self.mapper = LinearColorMapper(palette=wind_palette(), low=w.wind_range[0], high=w.wind_range[1])
        fig = figure(x_range=(x0, x1), y_range=(y0, y1), match_aspect=True, output_backend=backend, sizing_mode="stretch_both",
                     tools="pan,wheel_zoom,box_zoom,reset,tap,save", active_scroll="wheel_zoom", min_height=480,
                     x_axis_label="east (m)", y_axis_label="north (m)", title=f"{w.name}: live traffic map")
        self.figure = fig
        count = len(w.regions["x0"])
        self.regions = ColumnDataSource(dict(w.regions, speed=np.zeros(count), line=["#00000000"] * count, hatch=[" "] * count,
                                             region=list(range(count))), name="regions")
        fig.quad(left="x0", right="x1", bottom="y0", top="y1", source=self.regions, fill_alpha=0.8,
                 fill_color={"field": "speed", "transform": self.mapper}, line_color="line", line_width=2.0,
                 hatch_pattern="hatch", hatch_color="black", hatch_alpha=0.35, hatch_scale=10)
        fig.add_layout(ColorBar(color_mapper=self.mapper, title="wind (m/s)", width=12), "right")
        for occupied, (bx0, bx1, by0, by1) in w.rasters:
            fig.image(image=[np.where(occupied, 1.0, np.nan)], x=bx0, y=by0, dw=bx1 - bx0, dh=by1 - by0, palette=["#555555"])
        fig.patches([p[0] for p in w.obstacles], [p[1] for p in w.obstacles], fill_color="dimgray", line_color=OBSTACLE_COLOUR,
                    fill_alpha=0.9, name="obstacles")
        ids = w.uav_ids
        colours = [w.colours[i] for i in ids]
        fig.scatter([w.starts[i][0] for i in ids], [w.starts[i][1] for i in ids], marker="circle", size=8, color=colours,
                    line_color="black")
        fig.scatter([w.goals[i][0] for i in ids], [w.goals[i][1] for i in ids], marker="star", size=13, color=colours, line_color="black")
        self.superseded = ColumnDataSource(dict(xs=[], ys=[], colour=[]), name="superseded")
        fig.multi_line("xs", "ys", source=self.superseded, line_color="colour", line_dash="dotted", line_alpha=0.6, line_width=1.2)
        self.plans = ColumnDataSource(dict(xs=[], ys=[], colour=[], uav=[]), name="plans")
        fig.multi_line("xs", "ys", source=self.plans, line_color="colour", line_dash="dashed", line_width=1.4, line_alpha=0.9)
        self.trails = ColumnDataSource(dict(x=[], y=[], colour=[]), name="trails")
        fig.scatter("x", "y", source=self.trails, marker="circle", size=2.5, color="colour", line_color=None)
        self.sensing = ColumnDataSource(dict(x=[], y=[], r=[]), name="sensing")
        fig.circle("x", "y", radius="r", source=self.sensing, fill_color="#ffd92f", fill_alpha=0.15, line_color="#b8860b")
        self.tracked = ColumnDataSource(dict(x=[], y=[]), name="tracked")
        fig.scatter("x", "y", source=self.tracked, marker="circle", size=16, fill_color=None, line_color="#b8860b", line_width=2)
        self.movers = ColumnDataSource(dict(x=[], y=[], r=[], id=[]), name="movers")
        fig.circle("x", "y", radius="r", source=self.movers, fill_color=OBSTACLE_COLOUR, fill_alpha=0.4, line_color=OBSTACLE_COLOUR)
        fig.scatter("x", "y", source=self.movers, marker="square", size=9, color=OBSTACLE_COLOUR)
        self.uavs = ColumnDataSource(dict(id=[], x=[], y=[], angle=[], colour=[], marker=[], status=[], label=[]), name="uavs")
        drawn = fig.scatter("x", "y", source=self.uavs, marker="marker", angle="angle", size=15, fill_color="colour",
                            line_color="black", line_width=1.2)
        fig.text("x", "y", text="label", source=self.uavs, x_offset=9, y_offset=-9, text_font_size="9pt")
        fig.add_tools(HoverTool(renderers=[drawn], tooltips=[("UAV", "@id"), ("status", "@status"), ("at", "(@x{0.0}, @y{0.0})")]))
        self.uavs.selected.on_change("indices", self._tapped)
        self.choice = Select(title="selected UAV (its sensing range and what it tracks)", value="none",
                             options=["none"] + [str(i) for i in ids], width=300, name="selected")
        self.choice.on_change("value", lambda _a, _o, _n: self._refresh_selection())
        self.slider = Slider(start=0, end=1, value=0, step=1, title="wind snapshot", width=420, disabled=True)
        self.slider.on_change("value_throttled", self._slid)
        self.follow = CheckboxGroup(labels=["follow the flight's wind"], active=[0])
        self.status = Div(text="waiting for the flight", name="status", width=420)
        self.events = Div(text="", name="events", width=420, styles={"overflow-y": "auto", "max-height": "55vh", "font-size": "12px"})
        legend = Div(text="marker: " + ", ".join(f"{MARKERS[s].replace('_', ' ')} = {s}" for s in STATUSES)
                     + "; dashed: plan, dotted: superseded plan, dots: flown trail; hatched and outlined red: wind above "
                     f"zeta = {w.zeta:g} m/s", width=420, styles={"font-size": "11px"})
        side = column(self.status, self.choice, self.slider, self.follow, legend, Div(text="<b>events</b>"), self.events, width=440)
        doc.add_root(row(fig, side, sizing_mode="stretch_both"))
        doc.title = f"{w.name}: live map"
        self._sent: dict[int, int] = {}  # trail rows of each UAV already considered
        self._last_dot: dict[int, tuple[float, float]] = {}
        self._plan_version = -1
        self._winds: list[tuple[float, np.ndarray]] = []
        self._shown_wind = -1
        self._events_shown = -1
        self._frame: FlightFrame | None = None
        self.update()
        doc.add_periodic_callback(self.update, int(UPDATE_S * 1000))

    # -- each frame ----------------------------------------------------------------------
    def update(self) -> None:
        frame = self.source.frame()
        self._frame = frame
        self._draw_wind(frame)
        if frame.plan_version != self._plan_version or not self.plans.data["xs"] and frame.plans:
            self._draw_plans(frame)
        self._draw_trails(frame)
        w = self.world
        rows = frame.uavs
        self.uavs.data = dict(
            id=[u.id for u in rows], x=[u.x for u in rows], y=[u.y for u in rows],
            angle=[u.heading - math.pi / 2 for u in rows],  # the triangle points north at angle 0
            colour=[w.colours.get(u.id, "grey") for u in rows], marker=[MARKERS.get(u.status, "circle") for u in rows],
            status=[u.status for u in rows], label=[str(u.id) for u in rows])
        self.movers.data = dict(x=[o[1] for o in frame.obstacles], y=[o[2] for o in frame.obstacles],
                                r=[o[3] for o in frame.obstacles], id=[o[0] for o in frame.obstacles])
        self._refresh_selection()
        counts = {s: sum(u.status == s for u in rows) for s in STATUSES}
        self.status.text = (f"<b>flight time {frame.t:.1f} s</b> &nbsp; " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
                            + f"<br>{len(rows)} of {len(w.uav_ids)} UAVs heard")
        if len(frame.events) != self._events_shown:
            self._events_shown = len(frame.events)
            items = [f"<li>{_seconds(e.get('flight_time_s'))} {html.escape(str(e.get('text', '')))}</li>"
                     for e in reversed(frame.events[-EVENTS_SHOWN:])]
            self.events.text = f"<ul style='padding-left:14px;margin:0'>{''.join(items)}</ul>" if items else "none yet"

    def _draw_wind(self, frame: FlightFrame) -> None:
        self._winds = frame.winds
        count = len(self._winds)
        if count > 1:
            self.slider.disabled = False
            self.slider.end = count - 1
        if self.follow.active:
            wanted = self._in_force(frame.t)
            if self.slider.value != wanted:
                self.slider.value = wanted
        self._show_wind(int(self.slider.value))

    def _in_force(self, t: float) -> int:
        """The index of the wind snapshot in force at flight time t (the first before any)."""
        return max((i for i, (since, _) in enumerate(self._winds) if since <= t + 1e-6), default=0)

    def _show_wind(self, index: int) -> None:
        if not self._winds:
            return
        index = min(max(index, 0), len(self._winds) - 1)
        t, speeds = self._winds[index]
        key = (index, len(self._winds))
        if key == self._shown_wind:
            return
        self._shown_wind = key
        strong = np.asarray(speeds) > self.world.zeta
        self.regions.data.update(speed=np.asarray(speeds, dtype=float), line=[STRONG_WIND_COLOUR if s else "#00000000" for s in strong],
                                 hatch=["x" if s else " " for s in strong])
        ahead = " (announced)" if self._frame is not None and t > self._frame.t + 1e-6 else ""
        self.slider.title = f"wind snapshot {index + 1} of {len(self._winds)}: from t = {t:.0f} s{ahead}, {int(strong.sum())} regions above zeta"

    def _slid(self, _attr, _old, new) -> None:
        if self._frame is not None:
            if new != self._in_force(self._frame.t):
                self.follow.active = []  # the user looks at another snapshot: stop following
        self._show_wind(int(new))

    def _draw_plans(self, frame: FlightFrame) -> None:
        self._plan_version = frame.plan_version
        colours = self.world.colours
        ids = sorted(frame.plans)
        self.plans.data = dict(xs=[np.asarray(frame.plans[i])[:, 0].tolist() for i in ids],
                               ys=[np.asarray(frame.plans[i])[:, 1].tolist() for i in ids],
                               colour=[colours.get(i, "grey") for i in ids], uav=ids)
        old = [(i, p) for i in sorted(frame.superseded) for p in frame.superseded[i]]
        self.superseded.data = dict(xs=[np.asarray(p)[:, 0].tolist() for _, p in old], ys=[np.asarray(p)[:, 1].tolist() for _, p in old],
                                    colour=[colours.get(i, "grey") for i, _ in old])

    def _draw_trails(self, frame: FlightFrame) -> None:
        """Only the new points of each trail go to the page (``stream``); a replay that starts over clears them."""
        if any(len(rows) < self._sent.get(uav_id, 0) for uav_id, rows in frame.trails.items()):
            self.trails.data = dict(x=[], y=[], colour=[])
            self._sent.clear()
            self._last_dot.clear()
        xs, ys, cs = [], [], []
        for uav_id, rows in frame.trails.items():
            done, total = self._sent.get(uav_id, 0), len(rows)
            if total == done:
                continue
            last = self._last_dot.get(uav_id)
            colour = self.world.colours.get(uav_id, "grey")
            for _, x, y in rows[done:total]:
                if last is None or math.hypot(x - last[0], y - last[1]) >= TRAIL_SPACING_M:
                    xs.append(float(x))
                    ys.append(float(y))
                    cs.append(colour)
                    last = (x, y)
            self._sent[uav_id], self._last_dot[uav_id] = total, last
        if xs:
            self.trails.stream(dict(x=xs, y=ys, colour=cs))

    # -- the selected UAV ----------------------------------------------------------------
    def _tapped(self, _attr, _old, new) -> None:
        ids = self.uavs.data["id"]
        if new and new[0] < len(ids):
            self.choice.value = str(ids[new[0]])

    def _refresh_selection(self) -> None:
        frame, chosen = self._frame, self.choice.value
        me = None if frame is None or chosen == "none" else next((u for u in frame.uavs if str(u.id) == chosen), None)
        if me is None:
            self.sensing.data, self.tracked.data = dict(x=[], y=[], r=[]), dict(x=[], y=[])
            return
        self.sensing.data = dict(x=[me.x], y=[me.y], r=[self.world.sensing_range])
        where = {("vehicle", u.id): (u.x, u.y) for u in frame.uavs}
        where.update({("obstacle", o[0]): (o[1], o[2]) for o in frame.obstacles})
        seen = [where[tuple(key)] for key in me.tracked if tuple(key) in where]
        self.tracked.data = dict(x=[p[0] for p in seen], y=[p[1] for p in seen])


def _seconds(value) -> str:
    return f"[{value:7.1f} s]" if isinstance(value, (int, float)) else "[   -    ]"


class PageGate:
    """How many pages are open, and whether one more may be built now (a token bucket of ``PAGE_BUILDS``)."""

    def __init__(self, pages: int = MAX_PAGES, builds: tuple[float, float] = PAGE_BUILDS) -> None:
        self.limit, (self.burst, self.rate) = pages, builds
        self.open, self.refused = 0, 0
        self._tokens, self._at = self.burst, time.monotonic()
        self._lock = threading.Lock()

    def admit(self) -> bool:
        with self._lock:
            now = time.monotonic()
            self._tokens, self._at = min(self.burst, self._tokens + (now - self._at) * self.rate), now
            if self.open >= self.limit or self._tokens < 1.0:
                self.refused += 1
                return False
            self._tokens -= 1.0
            self.open += 1
            return True

    def closed(self) -> None:
        with self._lock:
            self.open = max(self.open - 1, 0)


def guard_transform(hosts: set[str]):
    """A Tornado output transform for every answer of the map's server: the framing and content policy
    headers, and 403 for a request to a host name that is not the map's (a rebound DNS name)."""
    from tornado.web import OutputTransform

    class Guard(OutputTransform):
        def __init__(self, request) -> None:
            self.foreign = request.host.lower() not in hosts

        def transform_first_chunk(self, status_code, headers, chunk, finishing):
            headers["X-Frame-Options"] = "DENY"
            headers["Content-Security-Policy"] = POLICY
            if not self.foreign:
                return status_code, headers, chunk
            body = b"this map answers only to its own address\n"
            for name in ("Content-Type", "Content-Length", "Transfer-Encoding", "Etag", "Set-Cookie"):
                headers.pop(name, None)
            headers["Content-Type"], headers["Content-Length"] = "text/plain", str(len(body))
            return 403, headers, body

        def transform_chunk(self, chunk, finishing):
            return b"" if self.foreign else chunk

    return Guard


class MapServer:
    """The Bokeh server of the map, on its own thread and event loop, bound to 127.0.0.1 only; its pages draw
    on `backend` (Bokeh's output backend: "canvas", or "webgl", which ``bench/livemap.py`` measures against)."""

    def __init__(self, source: FrameSource, port: int = DEFAULT_PORT, backend: str = "canvas") -> None:
        self.source, self.port, self.backend = source, port, backend
        self.pages = PageGate()
        self._thread: threading.Thread | None = None
        self._server = None
        self._loop = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def start(self) -> "MapServer":
        for name in ("bokeh", "tornado"):
            logging.getLogger(name).setLevel(logging.WARNING)
        ready, failures = threading.Event(), []
        self._thread = threading.Thread(target=self._serve, args=(ready, failures), name="live-map", daemon=True)
        self._thread.start()
        ready.wait(30)
        if failures:
            raise MapError(f"--map: cannot serve the map on 127.0.0.1:{self.port} ({failures[0]})")
        return self

    def _serve(self, ready: threading.Event, failures: list) -> None:
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import Server
        from tornado.ioloop import IOLoop

        asyncio.set_event_loop(asyncio.new_event_loop())
        try:
            origins = [f"127.0.0.1:{self.port}", f"localhost:{self.port}"]
            self._server = Server({"/": Application(FunctionHandler(self._page))}, io_loop=IOLoop.current(),
                                  port=self.port, address="127.0.0.1", allow_websocket_origin=origins,
                                  transforms=[guard_transform(set(origins))], unused_session_lifetime_milliseconds=UNUSED_PAGE_MS,
                                  check_unused_sessions_milliseconds=1000)
            self._server.start()
        except OSError as exc:
            failures.append(exc.strerror or str(exc))
            ready.set()
            return
        self._loop = self._server.io_loop
        ready.set()
        self._loop.start()

    def _page(self, doc) -> None:
        """A new page: the map, or a one-line refusal when too many are open or are being opened."""
        if not self.pages.admit():
            from bokeh.models import Div

            doc.add_root(Div(text=f"The live map has {self.pages.limit} pages open or is opening them too fast: close one, "
                                  "or try again in a minute."))
            return
        doc.on_session_destroyed(lambda _context: self.pages.closed())
        MapPage(doc, self.source, self.backend)

    def stop(self) -> None:
        if self._loop is None:
            return
        loop, server = self._loop, self._server

        def shut() -> None:
            server.stop()
            loop.stop()

        loop.add_callback(shut)
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._loop = None
