"""Fixtures: a real SQLite store in tmp_path and the thesis rig document."""
from __future__ import annotations

import json
import sqlite3

import pytest

from storage import open_store


@pytest.fixture()
def rig_doc(shared_dir) -> dict:
    return json.loads((shared_dir / "rigs" / "thesis-rig.json").read_text())


@pytest.fixture()
def db_path(tmp_path):
    return tmp_path / "calib.db"


@pytest.fixture()
def store(db_path):
    st = open_store(db_path)
    yield st
    st.close()


@pytest.fixture()
def rig_id(store, rig_doc) -> int:
    return store.add_rig("bench", rig_doc, author="setup")


def dump_db(db_path) -> list[str]:
    """Every row of the database as SQL text (a fingerprint of the whole state)."""
    con = sqlite3.connect(db_path)
    try:
        return list(con.iterdump())
    finally:
        con.close()


@pytest.fixture()
def db_dump(db_path):
    """``db_dump()`` -> the whole database as SQL text, to compare before/after a refused write."""
    return lambda: dump_db(db_path)
