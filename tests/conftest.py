"""Shared fixtures. ``SHARED`` is the contracts folder beside the repository."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"contracts folder not found at {SHARED} (clone next to shared/)")
    return SHARED


@pytest.fixture(scope="session")
def thesis_rig():
    from rig.io import default_rig
    return default_rig()


# --------------------------------------------------------------------------- PostgreSQL

def _pg_unavailable(why: str):
    """A PostgreSQL test without a server: a failure under CI (``.ci/run`` installs Debian's
    ``postgresql``), a skip on a developer machine without it."""
    import os

    if os.environ.get("CI"):
        pytest.fail(f"PostgreSQL is needed under CI: {why}")
    pytest.skip(f"needs PostgreSQL: {why}")


@pytest.fixture(scope="session")
def pg_cluster():
    """One temporary PostgreSQL cluster for the whole session (``storage.pgcluster.TempCluster``:
    initdb + pg_ctl on a free localhost port, as the ``postgres`` user when run as root); removed
    at the end."""
    from storage.pgcluster import ClusterError, TempCluster

    try:
        import psycopg  # noqa: F401
    except ImportError as e:
        _pg_unavailable(f"the psycopg driver is not installed ({e})")
    try:
        cluster = TempCluster().start()
    except ClusterError as e:
        _pg_unavailable(str(e))
    base = cluster.base
    yield cluster
    cluster.stop()
    assert not base.exists(), f"the temporary cluster {base} was not removed"


_pg_db_counter = iter(range(1, 10**9))


@pytest.fixture
def pg_database(pg_cluster):
    """A fresh, empty database on the session cluster: ``(name, url)``; dropped afterwards."""
    name = f"t{next(_pg_db_counter)}"
    url = pg_cluster.create_database(name)
    yield name, url
    pg_cluster.drop_database(name)


@pytest.fixture
def pg_url(pg_database) -> str:
    return pg_database[1]


@pytest.fixture
def pg_console_database(pg_cluster):
    """A fresh database owned by a fresh login role, as the consoles would use it:
    ``(role, url_as_role, url_as_superuser)``. ``pg_cluster.set_login(role, False)`` is an outage for
    the role's clients while the superuser URL still works (another site activating meanwhile)."""
    n = next(_pg_db_counter)
    role, name = f"console{n}", f"t{n}"
    pg_cluster.create_role(role)
    url = pg_cluster.create_database(name, owner=role)
    yield role, url, pg_cluster.url(name)
    pg_cluster.drop_database(name)
    pg_cluster.drop_role(role)
