"""Fixtures: a real store on both backends (a SQLite file in tmp_path, a fresh database on the
session's temporary PostgreSQL cluster) and the thesis rig document.

Every test that takes ``db`` / ``store`` runs once per backend (ids ``[sqlite]`` and
``[postgresql]``); SQLite-only tests take ``db_path``."""
from __future__ import annotations

import json

import pytest
from sqlalchemy import MetaData, create_engine, select

from storage import open_store
from storage.engine import database_url

BACKENDS = ("sqlite", "postgresql")


@pytest.fixture()
def rig_doc(shared_dir) -> dict:
    return json.loads((shared_dir / "rigs" / "thesis-rig.json").read_text())


@pytest.fixture()
def db_path(tmp_path):
    return tmp_path / "calib.db"


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    return request.param


@pytest.fixture()
def db(backend, request, tmp_path) -> str:
    """The database location for the backend under test: a file path or a PostgreSQL URL."""
    if backend == "sqlite":
        return str(tmp_path / "calib.db")
    return request.getfixturevalue("pg_url")


@pytest.fixture()
def store(db):
    st = open_store(db)
    yield st
    st.close()


@pytest.fixture()
def rig_id(store, rig_doc) -> int:
    return store.add_rig("bench", rig_doc, author="setup")


def dump_db(db) -> list[tuple]:
    """Every row of every table, table by table in a fixed order (a fingerprint of the whole state,
    the same on both backends). Reflected, so tables added by later migrations are included."""
    engine = create_engine(database_url(db))
    try:
        md = MetaData()
        md.reflect(engine)
        out: list[tuple] = []
        with engine.connect() as conn:
            for name in sorted(md.tables):
                t = md.tables[name]
                rows = conn.execute(select(t).order_by(*t.columns)).all()
                out += [(name, *map(repr, r)) for r in rows]
        return out
    finally:
        engine.dispose()


@pytest.fixture()
def db_dump(db):
    """``db_dump()`` -> the whole database as rows, to compare before/after a refused write."""
    return lambda: dump_db(db)


@pytest.fixture()
def raw_engine(db):
    """A plain SQLAlchemy engine on the same database (to look under the store, or tamper with it)."""
    engine = create_engine(database_url(db))
    yield engine
    engine.dispose()
