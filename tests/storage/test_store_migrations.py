"""Schema: migrations idempotent, newer schema refused, SQLite settings, PostgreSQL DDL portability."""
import sqlite3

import pytest
from sqlalchemy import create_engine, inspect, insert
from sqlalchemy.dialects import postgresql
from sqlalchemy.exc import IntegrityError
from sqlalchemy.schema import CreateIndex, CreateTable

from storage import SchemaTooNewError, StoreError, open_store
from storage import schema
from storage.migrations import LATEST, MIGRATIONS, applied


def test_open_twice_is_idempotent(db_path, rig_doc):
    st = open_store(db_path)
    st.add_rig("r", rig_doc)
    st.close()
    st = open_store(db_path)
    try:
        assert applied(st.engine) == [(m[0], m[1]) for m in MIGRATIONS] and st.schema_version == LATEST
        assert [r.name for r in st.list_rigs()] == ["r"]
    finally:
        st.close()


def test_newer_schema_refused(db_path, rig_doc):
    open_store(db_path).close()
    con = sqlite3.connect(db_path)
    with con:
        con.execute("INSERT INTO schema_version (version, name, applied_utc) VALUES (?, 'from the future', "
                    "'2030-01-01 00:00:00.000000')", (LATEST + 1,))
    con.close()
    with pytest.raises(SchemaTooNewError, match=f"version {LATEST + 1}, newer than this oitrack knows"):
        open_store(db_path)


def test_sqlite_settings(store, db_path):
    con = sqlite3.connect(db_path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # persistent in the file
    con.close()
    with store.engine.connect() as c:
        assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert c.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 1000
        assert c.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL


def test_foreign_keys_guard_active_versions(store, rig_id, rig_doc):
    v = store.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0, 9.81, 0]}, {}, None, "a", "")
    from datetime import datetime, timezone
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
    with pytest.raises(StoreError, match="unsupported database"):
        open_store("mysql://u@localhost/x")
    with pytest.raises(StoreError, match="in-memory"):
        open_store(":memory:")
    st = open_store(f"sqlite:///{tmp_path / 'url.db'}")
    assert st.list_rigs() == [] and (tmp_path / "url.db").exists()
    st.close()


def test_postgresql_url_accepted_by_design():
    try:
        create_engine("postgresql://u@127.0.0.1:1/x")
    except ModuleNotFoundError:
        with pytest.raises(StoreError, match="driver"):
            open_store("postgresql://u@127.0.0.1:1/x")
    else:
        pytest.skip("a PostgreSQL driver is installed; connecting needs a server (not tested here)")
