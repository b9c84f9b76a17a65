"""Schema: migrations idempotent and race-free, newer schema refused, backend settings, locations."""
import sqlite3
import threading
from datetime import datetime, timezone

import pytest
from sqlalchemy import inspect, insert
from sqlalchemy.dialects import postgresql
from sqlalchemy.exc import IntegrityError
from sqlalchemy.schema import CreateIndex, CreateTable

from storage import SchemaTooNewError, StoreError, open_store
from storage import schema
from storage.engine import backend_of, check_location, database_url, display_location
from storage.migrations import LATEST, MIGRATIONS, applied


def test_open_twice_is_idempotent(db, rig_doc):
    st = open_store(db)
    st.add_rig("r", rig_doc)
    st.close()
    st = open_store(db)
    try:
        assert applied(st.engine) == [(m[0], m[1]) for m in MIGRATIONS] and st.schema_version == LATEST
        assert [r.name for r in st.list_rigs()] == ["r"]
    finally:
        st.close()


def test_consoles_opening_a_new_database_at_once_migrate_it_once(db):
    # every console runs the migrations on open: racing openers must not both create the tables
    stores, errors = [], []
    barrier = threading.Barrier(4)

    def opener():
        try:
            barrier.wait()
            stores.append(open_store(db))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=opener) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        assert errors == []
        assert applied(stores[0].engine) == [(m[0], m[1]) for m in MIGRATIONS]
    finally:
        for st in stores:
            st.close()


def test_newer_schema_refused(db, raw_engine):
    open_store(db).close()
    with raw_engine.begin() as con:
        con.execute(insert(schema.schema_version).values(version=LATEST + 1, name="from the future",
                                                         applied_utc=datetime(2030, 1, 1, tzinfo=timezone.utc)))
    with pytest.raises(SchemaTooNewError, match=f"version {LATEST + 1}, newer than this oitrack knows"):
        open_store(db)


@pytest.mark.parametrize("backend", ["sqlite"])
def test_sqlite_settings(store, db_path):
    con = sqlite3.connect(db_path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # persistent in the file
    con.close()
    with store.engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert c.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
        assert c.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL


@pytest.mark.parametrize("backend", ["postgresql"])
def test_postgresql_settings(store):
    assert store.engine.dialect.driver == "psycopg"
    with store.engine.connect() as c:
        assert c.exec_driver_sql("SHOW application_name").scalar() == "oitrack"
        assert c.exec_driver_sql("SHOW transaction_isolation").scalar() == "read committed"  # writers
    with store._read() as c:  # readers: one snapshot for the whole read
        assert c.exec_driver_sql("SHOW transaction_isolation").scalar() == "repeatable read"
    cols = {c["name"]: c["type"] for c in inspect(store.engine).get_columns("calibration_versions")}
    assert type(cols["params"]).__name__ == "JSONB"
    assert "TIME ZONE" in str(inspect(store.engine).get_columns("rigs")[3]["type"]).upper() or \
        getattr(inspect(store.engine).get_columns("rigs")[3]["type"], "timezone", False)


def test_foreign_keys_guard_active_versions(store, rig_id, rig_doc):
    v = store.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0, 9.81, 0]}, {}, None, "a", "")
    row = dict(rig_id=rig_id, kind="camera", target_index=0, version_id=v.id,  # version of another target
               activated_utc=datetime.now(timezone.utc), activated_by="evil")
    with pytest.raises(IntegrityError):
        with store.engine.begin() as c:
            c.execute(insert(schema.active_versions).values(**row))
    assert store.active(rig_id, "camera", 0) is None


def test_migrated_schema_matches_current_tables(store):
    insp = inspect(store.engine)
    assert set(insp.get_table_names()) == set(schema.metadata.tables)
    for name, table in schema.metadata.tables.items():
        assert [c["name"] for c in insp.get_columns(name)] == [c.name for c in table.columns], name


def test_ddl_compiles_for_postgresql():
    dialect = postgresql.dialect()
    ddl = "\n".join(str(CreateTable(t).compile(dialect=dialect)) for t in schema.metadata.sorted_tables)
    ddl += "\n".join(str(CreateIndex(i).compile(dialect=dialect))
                     for t in schema.metadata.sorted_tables for i in t.indexes)
    assert "JSONB" in ddl and "TIMESTAMP WITH TIME ZONE" in ddl and "FOREIGN KEY(version_id, rig_id, kind" in ddl


def test_locations(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        open_store(tmp_path / "no" / "x.db")
    with pytest.raises(StoreError, match="is a folder"):
        open_store(tmp_path)
    with pytest.raises(StoreError, match="unsupported database"):
        open_store("mysql://u@localhost/x")
    with pytest.raises(StoreError, match="in-memory"):
        open_store(":memory:")
    with pytest.raises(StoreError, match="in-memory"):
        open_store("sqlite://")
    with pytest.raises(StoreError, match="needs a database name"):
        open_store("postgresql://u@127.0.0.1:5432")
    with pytest.raises(StoreError, match="psycopg2"):
        open_store("postgresql+psycopg2://u@127.0.0.1:5432/x")
    st = open_store(f"sqlite:///{tmp_path / 'url.db'}")
    assert st.list_rigs() == [] and (tmp_path / "url.db").exists()
    st.close()


def test_location_forms_without_connecting(tmp_path):
    # the bare postgresql:// (and postgres://) means psycopg 3, the driver oitrack installs
    for given in ("postgresql://al:pw@db.example:5433/oi", "postgres://al:pw@db.example:5433/oi",
                  "postgresql+psycopg://al:pw@db.example:5433/oi"):
        assert database_url(given) == "postgresql+psycopg://al:pw@db.example:5433/oi"
        assert backend_of(given) == "postgresql"
        assert "pw" not in display_location(given) and "***" in display_location(given)
    assert check_location(tmp_path / "x.db") == f"sqlite:///{tmp_path / 'x.db'}"
    assert backend_of(str(tmp_path / "x.db")) == "sqlite" and display_location("a/b.db") == "a/b.db"


def test_unreachable_postgresql_is_one_clear_error():
    from storage import UnavailableError
    from storage.pgcluster import free_port

    port = free_port()  # nothing listens there
    with pytest.raises(UnavailableError) as ei:
        open_store(f"postgresql://nobody:secret@127.0.0.1:{port}/x?connect_timeout=2")
    msg = str(ei.value)
    assert msg.startswith(f"database postgresql+psycopg://nobody:***@127.0.0.1:{port}/x") and "unavailable" in msg
    assert "secret" not in msg and "\n" not in msg
