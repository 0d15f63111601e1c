"""The historical database of paper III.A (Table 1): wind scenarios, missions and their paths.

One interface, two backends with the same schema and behaviour:
  - SQLite (the embedded default): a file with a rollback journal (no memory-mapped -shm that another process
    could truncate under us: that is SIGBUS), every write one transaction; any fault of the file is a StoreError;
  - PostgreSQL through psycopg 3 (``postgresql://...``), for ground stations sharing one store.

Each row of Table 1 is a *plan*: a wind scenario, the mission (the UAVs' starts and goals, by a
key the planning service derives) and one path per UAV, with how it was made (fresh A* or tuned
from an earlier plan, at what distance) and when. Writes of a plan are one transaction that
also locks its mission, so a plan is stored whole or not at all and plan ids of one mission
become visible in increasing order (``plans_after`` relies on that). The schema carries a
version; a database of another or unknown version is refused with a clear message.
"""

from __future__ import annotations

import json
import sqlite3
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
METHODS = ("astar", "tuned")
TABLES = ("meta", "missions", "scenarios", "plans", "paths")


class StoreError(Exception):
    """The store cannot be opened or used; the message says which store and why."""


@dataclass(frozen=True)
class PathRecord:
    uav_id: int
    waypoints: np.ndarray
    length: float
    method: str  # "astar" or "tuned"
    repaired: int = 0


@dataclass(frozen=True)
class PlanRecord:
    id: int
    mission_id: int
    scenario_id: int
    rows: int
    cols: int
    speeds: np.ndarray
    method: str
    tuned_from: int | None
    distance: float | None
    seconds: float
    created_at: float
    paths: dict[int, PathRecord]


def _blob(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _array(blob: bytes, columns: int | None = None) -> np.ndarray:
    values = np.frombuffer(bytes(blob), dtype="<f8").copy()
    return values.reshape(-1, columns) if columns else values


def _ddl(ident: str, blob: str, real: str) -> list[str]:
    return [
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        f"CREATE TABLE missions (id {ident}, key TEXT NOT NULL UNIQUE, description TEXT NOT NULL, created_at {real} NOT NULL)",
        f"CREATE TABLE scenarios (id {ident}, rows INTEGER NOT NULL, cols INTEGER NOT NULL, speeds {blob} NOT NULL, created_at {real} NOT NULL)",
        f"CREATE TABLE plans (id {ident}, mission_id BIGINT NOT NULL REFERENCES missions(id), "
        f"scenario_id BIGINT NOT NULL REFERENCES scenarios(id), method TEXT NOT NULL CHECK (method IN ('astar', 'tuned')), "
        f"tuned_from BIGINT REFERENCES plans(id), distance {real}, seconds {real} NOT NULL, created_at {real} NOT NULL)",
        f"CREATE TABLE paths (plan_id BIGINT NOT NULL REFERENCES plans(id), uav_id INTEGER NOT NULL, "
        f"method TEXT NOT NULL CHECK (method IN ('astar', 'tuned')), repaired INTEGER NOT NULL, length {real} NOT NULL, "
        f"waypoints {blob} NOT NULL, PRIMARY KEY (plan_id, uav_id))",
        "CREATE INDEX plans_by_mission ON plans (mission_id, id)",
    ]


class Store(ABC):
    """Table 1 over a SQL database. Use `open_store(url)`; close it (or use `with`)."""

    url: str
    created: bool = False  # this opening created the schema (a new database)

    # -- backend hooks ---------------------------------------------------------------------
    @abstractmethod
    def _transaction(self) -> Any: ...

    @abstractmethod
    def _execute(self, cursor: Any, sql: str, params: Sequence[Any] = ()) -> Any: ...

    @abstractmethod
    def _existing_tables(self) -> set[str]: ...

    @abstractmethod
    def _batches(self, sql: str, params: Sequence[Any], size: int) -> Iterator[list[tuple]]:
        """The rows of a read-only query, `size` at a time, streamed (never all in memory)."""

    @abstractmethod
    def _lock_mission(self, cursor: Any, mission_id: int) -> None: ...

    @abstractmethod
    def _create_schema(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- schema ----------------------------------------------------------------------------
    def _check_schema(self, create: bool) -> None:
        tables = self._existing_tables()
        if not tables & set(TABLES):
            if not create:
                raise StoreError(f"{self.url}: holds no planner database (`planner db build` makes one)")
            self._create_schema()
            self.created = True
            return
        if "meta" not in tables:
            raise StoreError(f"{self.url}: holds tables but no planner schema version; it is not a planner database")
        with self._transaction() as cur:
            row = self._execute(cur, "SELECT value FROM meta WHERE key = ?", ("schema_version",)).fetchone()
        if row is None:
            raise StoreError(f"{self.url}: has no schema version; it is not a planner database")
        if str(row[0]) != str(SCHEMA_VERSION):
            raise StoreError(
                f"{self.url}: schema version {row[0]}, but this planner reads version {SCHEMA_VERSION}; "
                "use a planner of that version or a new database (nothing was changed)"
            )
        missing = set(TABLES) - tables
        if missing:
            raise StoreError(f"{self.url}: schema version {SCHEMA_VERSION} but tables {sorted(missing)} are missing")

    def _write_schema(self, cur: Any, statements: list[str]) -> None:
        for statement in statements:
            self._execute(cur, statement)
        self._execute(cur, "INSERT INTO meta (key, value) VALUES (?, ?)", ("schema_version", str(SCHEMA_VERSION)))

    # -- missions --------------------------------------------------------------------------
    def mission_id(self, key: str, description: dict) -> int:
        """The id of the mission with this key, creating it if new (safe under concurrency)."""
        with self._transaction() as cur:
            self._execute(
                cur,
                "INSERT INTO missions (key, description, created_at) VALUES (?, ?, ?) ON CONFLICT (key) DO NOTHING",
                (key, json.dumps(description, sort_keys=True), time.time()),
            )
            return int(self._execute(cur, "SELECT id FROM missions WHERE key = ?", (key,)).fetchone()[0])

    def find_mission(self, key: str) -> int | None:
        with self._transaction() as cur:
            row = self._execute(cur, "SELECT id FROM missions WHERE key = ?", (key,)).fetchone()
        return None if row is None else int(row[0])

    # -- plans -----------------------------------------------------------------------------
    def insert_plan(
        self,
        mission_id: int,
        rows: int,
        cols: int,
        speeds: np.ndarray,
        paths: Sequence[PathRecord],
        seconds: float,
        tuned_from: int | None = None,
        distance: float | None = None,
    ) -> tuple[int, int]:
        """Store one row of Table 1 atomically. Returns (scenario id, plan id)."""
        speeds = np.asarray(speeds, dtype=float).ravel()
        if speeds.size != rows * cols:
            raise StoreError(f"{self.url}: a wind scenario of {rows} x {cols} regions needs {rows * cols} speeds, got {speeds.size}")
        method = "tuned" if any(p.method == "tuned" for p in paths) else "astar"
        now = time.time()
        with self._transaction() as cur:
            self._lock_mission(cur, mission_id)
            scenario_id = self._execute(
                cur, "INSERT INTO scenarios (rows, cols, speeds, created_at) VALUES (?, ?, ?, ?) RETURNING id", (rows, cols, _blob(speeds), now)
            ).fetchone()[0]
            plan_id = self._execute(
                cur,
                "INSERT INTO plans (mission_id, scenario_id, method, tuned_from, distance, seconds, created_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?) RETURNING id",
                (mission_id, scenario_id, method, tuned_from, distance, seconds, now),
            ).fetchone()[0]
            for p in paths:
                self._execute(
                    cur,
                    "INSERT INTO paths (plan_id, uav_id, method, repaired, length, waypoints) VALUES (?, ?, ?, ?, ?, ?)",
                    (plan_id, p.uav_id, p.method, p.repaired, p.length, _blob(p.waypoints)),
                )
        return int(scenario_id), int(plan_id)

    def delete_plan(self, plan_id: int) -> bool:
        """Take one plan (its paths and its wind scenario) out atomically; plans tuned from it keep their
        paths and forget where they came from. False when there is no such plan."""
        with self._transaction() as cur:
            row = self._execute(cur, "SELECT scenario_id FROM plans WHERE id = ?", (plan_id,)).fetchone()
            if row is None:
                return False
            self._execute(cur, "UPDATE plans SET tuned_from = NULL WHERE tuned_from = ?", (plan_id,))
            self._execute(cur, "DELETE FROM paths WHERE plan_id = ?", (plan_id,))
            self._execute(cur, "DELETE FROM plans WHERE id = ?", (plan_id,))
            self._execute(cur, "DELETE FROM scenarios WHERE id = ?", (row[0],))
        return True

    _OF_MISSION = "FROM plans p JOIN scenarios s ON s.id = p.scenario_id WHERE p.mission_id = ? AND p.id > ?"  # (mission, after plan id)
    _ON_GRID = " AND s.rows = ? AND s.cols = ?"
    _PLANS = "SELECT p.id, s.rows, s.cols, s.speeds " + _OF_MISSION

    def plans_after(self, mission_id: int, after_plan_id: int = 0) -> Iterator[tuple[int, int, int, np.ndarray]]:
        """(plan id, rows, cols, speeds) of the mission's plans with ids above `after_plan_id`, in id order."""
        for batch in self._batches(self._PLANS + " ORDER BY p.id", (mission_id, after_plan_id), 4096):
            for plan_id, r, c, blob in batch:
                yield int(plan_id), int(r), int(c), _array(blob)

    def count_plans(self, mission_id: int, rows: int, cols: int, after_plan_id: int = 0) -> int:
        """How many plans `scenario_batches` would give now."""
        with self._transaction() as cur:
            row = self._execute(cur, "SELECT count(*) " + self._OF_MISSION + self._ON_GRID, (mission_id, after_plan_id, rows, cols)).fetchone()
        return int(row[0])

    def scenario_batches(self, mission_id: int, rows: int, cols: int, after_plan_id: int = 0, size: int = 8192) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(plan ids, speeds as (n, rows * cols)) of the mission's plans on a rows x cols grid with ids
        above `after_plan_id`, in id order, `size` plans at a time: how an index of 10^6 scenarios loads."""
        sql = self._PLANS + self._ON_GRID + " ORDER BY p.id"
        for batch in self._batches(sql, (mission_id, after_plan_id, rows, cols), size):
            ids = np.fromiter((row[0] for row in batch), dtype=np.int64, count=len(batch))
            speeds = np.frombuffer(b"".join(bytes(row[3]) for row in batch), dtype="<f8").reshape(len(batch), rows * cols)
            yield ids, speeds

    def load_plan(self, plan_id: int) -> PlanRecord:
        with self._transaction() as cur:
            row = self._execute(
                cur,
                "SELECT p.id, p.mission_id, p.scenario_id, s.rows, s.cols, s.speeds, p.method, p.tuned_from, p.distance, "
                "p.seconds, p.created_at FROM plans p JOIN scenarios s ON s.id = p.scenario_id WHERE p.id = ?",
                (plan_id,),
            ).fetchone()
            if row is None:
                raise StoreError(f"{self.url}: no plan {plan_id}")
            path_rows = self._execute(
                cur, "SELECT uav_id, waypoints, length, method, repaired FROM paths WHERE plan_id = ? ORDER BY uav_id", (plan_id,)
            ).fetchall()
        paths = {int(u): PathRecord(int(u), _array(w, 2), float(length), m, int(rep)) for u, w, length, m, rep in path_rows}
        pid, mid, sid, r, c, blob, method, tuned_from, distance, seconds, created = row
        return PlanRecord(
            int(pid), int(mid), int(sid), int(r), int(c), _array(blob), method,
            None if tuned_from is None else int(tuned_from), None if distance is None else float(distance),
            float(seconds), float(created), paths,
        )

    def stats(self) -> dict:
        with self._transaction() as cur:
            count = lambda sql: int(self._execute(cur, sql).fetchone()[0])  # noqa: E731
            by_method = dict(self._execute(cur, "SELECT method, COUNT(*) FROM plans GROUP BY method").fetchall())
            missions = self._execute(
                cur,
                "SELECT m.id, m.description, COUNT(p.id) FROM missions m LEFT JOIN plans p ON p.mission_id = m.id "
                "GROUP BY m.id, m.description ORDER BY m.id",
            ).fetchall()
            out = {
                "url": self.url,
                "schema_version": SCHEMA_VERSION,
                "scenarios": count("SELECT COUNT(*) FROM scenarios"),
                "plans": count("SELECT COUNT(*) FROM plans"),
                "paths": count("SELECT COUNT(*) FROM paths"),
                "plans_by_method": {m: int(by_method.get(m, 0)) for m in METHODS},
                "missions": [{"id": int(i), "plans": int(n), **json.loads(d)} for i, d, n in missions],
            }
        return out

    def check_consistency(self) -> list[str]:
        """Problems found (empty when consistent): plans without all their paths, orphans."""
        problems = []
        with self._transaction() as cur:
            for sql, what in (
                ("SELECT COUNT(*) FROM plans p WHERE NOT EXISTS (SELECT 1 FROM paths x WHERE x.plan_id = p.id)", "plans without paths"),
                ("SELECT COUNT(*) FROM scenarios s WHERE NOT EXISTS (SELECT 1 FROM plans p WHERE p.scenario_id = s.id)", "scenarios without a plan"),
                ("SELECT COUNT(*) FROM paths x WHERE NOT EXISTS (SELECT 1 FROM plans p WHERE p.id = x.plan_id)", "paths without a plan"),
            ):
                n = int(self._execute(cur, sql).fetchone()[0])
                if n:
                    problems.append(f"{n} {what}")
        return problems


class SqliteStore(Store):
    def __init__(self, path: Path, create: bool = True) -> None:
        self.path = Path(path)
        self.url = str(self.path)
        if not create and not self.path.is_file():
            raise StoreError(f"{self.url}: no such database file (`planner db build` makes one)")
        try:
            if create:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = sqlite3.connect(str(self.path), timeout=60.0, isolation_level=None, check_same_thread=False)
            self._conn.execute("PRAGMA busy_timeout = 60000")
            self._conn.execute("PRAGMA journal_mode = DELETE")  # a rollback journal: no -shm file mapped into memory
            self._conn.execute("PRAGMA foreign_keys = ON")
            self._check_schema(create)
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.url}: cannot open as a SQLite planner database: {exc}") from None
        except OSError as exc:
            raise StoreError(f"{self.url}: cannot create the database file: {exc}") from None

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Cursor]:
        cur = self._conn.cursor()
        try:
            cur.execute("BEGIN IMMEDIATE")
            yield cur
            cur.execute("COMMIT")
        except sqlite3.Error as exc:  # a file truncated, made read-only or corrupt under us: one StoreError, nothing half-written
            self._rollback(cur)
            raise StoreError(f"{self.url}: {exc}") from None
        except BaseException:
            self._rollback(cur)
            raise
        finally:
            cur.close()

    def _rollback(self, cur: sqlite3.Cursor) -> None:
        try:
            if self._conn.in_transaction:
                cur.execute("ROLLBACK")
        except sqlite3.Error:
            pass  # the file is gone or broken: SQLite has rolled back what it could

    def _execute(self, cursor: sqlite3.Cursor, sql: str, params: Sequence[Any] = ()) -> sqlite3.Cursor:
        try:
            return cursor.execute(sql, tuple(params))
        except sqlite3.Error as exc:
            raise StoreError(f"{self.url}: {exc}") from None

    def _existing_tables(self) -> set[str]:
        try:
            return {r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.Error as exc:
            raise StoreError(f"{self.url}: {exc}") from None

    def _lock_mission(self, cursor: sqlite3.Cursor, mission_id: int) -> None:
        pass  # BEGIN IMMEDIATE already holds the database's write lock

    def _batches(self, sql: str, params: Sequence[Any], size: int) -> Iterator[list[tuple]]:
        cur = self._conn.cursor()  # no BEGIN: a read in WAL mode holds no lock that stops writers
        try:
            self._execute(cur, sql, params)
            while batch := cur.fetchmany(size):
                yield batch
        except sqlite3.Error as exc:
            raise StoreError(f"{self.url}: {exc}") from None
        finally:
            cur.close()

    def _create_schema(self) -> None:
        with self._transaction() as cur:
            if self._existing_tables() & set(TABLES):
                return
            self._write_schema(cur, _ddl("INTEGER PRIMARY KEY AUTOINCREMENT", "BLOB", "REAL"))

    def close(self) -> None:
        self._conn.close()


class PostgresStore(Store):
    def __init__(self, url: str, create: bool = True) -> None:
        import psycopg

        self.url = _redact(url)
        self._psycopg = psycopg
        try:
            self._conn = psycopg.connect(url, connect_timeout=5, autocommit=True)
        except psycopg.Error as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StoreError(f"{self.url}: cannot connect to the PostgreSQL server: {reason}") from None
        try:
            self._check_schema(create)
        except StoreError:
            self._conn.close()
            raise
        except psycopg.Error as exc:
            self._conn.close()
            raise StoreError(f"{self.url}: {exc}") from None

    @contextmanager
    def _transaction(self) -> Iterator[Any]:
        try:
            with self._conn.transaction():
                with self._conn.cursor() as cur:
                    yield cur
        except self._psycopg.OperationalError as exc:
            raise StoreError(f"{self.url}: lost the database connection: {str(exc).strip()}") from None

    def _execute(self, cursor: Any, sql: str, params: Sequence[Any] = ()) -> Any:
        try:
            cursor.execute(sql.replace("?", "%s"), tuple(params))
        except self._psycopg.OperationalError:
            raise
        except self._psycopg.Error as exc:
            raise StoreError(f"{self.url}: {str(exc).strip()}") from None
        return cursor

    def _existing_tables(self) -> set[str]:
        with self._transaction() as cur:
            cur.execute("SELECT table_name FROM information_schema.tables WHERE table_schema = current_schema()")
            return {r[0] for r in cur.fetchall()}

    def _lock_mission(self, cursor: Any, mission_id: int) -> None:
        self._execute(cursor, "SELECT id FROM missions WHERE id = ? FOR UPDATE", (mission_id,))

    def _batches(self, sql: str, params: Sequence[Any], size: int) -> Iterator[list[tuple]]:
        # A server-side cursor in binary: the server hands the rows over `size` at a time, bytea as bytes.
        try:
            with self._conn.transaction(), self._conn.cursor(name="planner_batches", binary=True) as cur:
                cur.execute(sql.replace("?", "%s"), tuple(params))
                while batch := cur.fetchmany(size):
                    yield batch
        except self._psycopg.OperationalError as exc:
            raise StoreError(f"{self.url}: lost the database connection: {str(exc).strip()}") from None
        except self._psycopg.Error as exc:
            raise StoreError(f"{self.url}: {str(exc).strip()}") from None

    def _create_schema(self) -> None:
        with self._transaction() as cur:
            cur.execute("SELECT pg_advisory_xact_lock(482101)")  # one creator at a time
            cur.execute("SELECT COUNT(*) FROM information_schema.tables WHERE table_schema = current_schema() AND table_name = 'meta'")
            if cur.fetchone()[0]:
                return
            self._write_schema(cur, _ddl("BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY", "BYTEA", "DOUBLE PRECISION"))

    def close(self) -> None:
        self._conn.close()


def _redact(url: str) -> str:
    """The URL without its password, for messages."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        creds, host = rest.rsplit("@", 1)
        return f"{scheme}://{creds.split(':', 1)[0]}@{host}"
    return url


def default_database_path() -> Path:
    import platformdirs

    return Path(platformdirs.user_data_dir("utm-groundstation")) / "history.sqlite"


def open_store(url: str | Path | None = None, create: bool = True) -> Store:
    """`postgresql://...` opens PostgreSQL; a path or `sqlite:///path` opens SQLite; None the default file.
    With ``create=False`` (read-only commands) a database that does not exist yet is an error instead of
    being made empty; ``Store.created`` says whether this opening made it."""
    if url is None:
        return SqliteStore(default_database_path(), create)
    text = str(url)
    if text.startswith(("postgresql://", "postgres://")):
        return PostgresStore(text, create)
    if text.startswith("sqlite:///"):
        text = text[len("sqlite:///") :]  # sqlite:///rel/path or sqlite:////abs/path
    elif "://" in text:
        raise StoreError(f"{text}: unknown database URL scheme (use a file path, sqlite:///PATH or postgresql://...)")
    return SqliteStore(Path(text), create)
