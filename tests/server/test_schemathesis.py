"""Schemathesis against the OpenAPI description of the running console: every operation, valid and
invalid inputs (positive and negative generation), no server error.

The console answers a documented 503 (``{"detail": ...}``) where something is not available in the
current state (no estimate yet, no device running, no store): that is an answer, not a failure; any
other 5xx (an exception, a 500 from a handler) fails the test. The number of examples per operation
is bounded (``OITRACK_SCHEMATHESIS_EXAMPLES``, default 10) to keep the suite's share small; the
totals are printed (run with ``-s``).
"""
from __future__ import annotations

import os
from collections import Counter

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402

from tests.server.conftest import LiveServer, make_settings  # noqa: E402

EXAMPLES = int(os.environ.get("OITRACK_SCHEMATHESIS_EXAMPLES", "10"))
SEEN: Counter = Counter()  # (operation, status) -> count, printed at the end


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("schemathesis")
    srv = LiveServer(make_settings(tmp, db=tmp / "calibrations.db")).start()
    srv.wait_pose()
    yield srv
    srv.stop()
    ops = {op for op, _ in SEEN}
    n5 = sum(n for (_, st), n in SEEN.items() if st >= 500)
    print(f"\nschemathesis: {len(ops)} operations, {sum(SEEN.values())} cases, {n5} 5xx (documented 503s), "
          f"statuses {dict(Counter(st for (_, st) in SEEN.elements()))}")


def _openapi() -> dict:
    """The OpenAPI document of the app (built, not served: nothing is started at collection)."""
    import tempfile
    from pathlib import Path

    from server.app import create_app

    return create_app(make_settings(Path(tempfile.gettempdir()) / "oitrack-openapi")).openapi()


schema = schemathesis.openapi.from_dict(_openapi())
schema.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE])


def _documented(case, status: int) -> bool:
    return str(status) in (case.operation.definition.raw.get("responses") or {})


@pytest.mark.slow
@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
def test_no_server_errors(case, api):
    # the server's own client's headers and cookies: a credential, once access control is in place
    r = case.call(base_url=api.url, headers=dict(api.http.headers), cookies=dict(api.http.cookies), timeout=30)
    SEEN[(case.operation.label, r.status_code)] += 1
    if r.status_code >= 500:
        ok = r.status_code == 503 and _documented(case, 503) and isinstance(r.json().get("detail"), str)
        assert ok, f"{case.operation.label}: {r.status_code} {r.text[:300]}\n{case.as_curl_command()}"
    assert len(r.content) < 4 << 20 or "download" in case.operation.label  # never a huge echo
