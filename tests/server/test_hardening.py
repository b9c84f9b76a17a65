"""Nothing a client sends breaks the console (issue #13, "Server errors from bad input"): each input that
gave a 500, a dropped connection or a 31 MB echo, against the real app under uvicorn."""
from __future__ import annotations

import json
import socket

import pytest
from websockets.exceptions import InvalidStatus

from server.hardening import JsonInputError, safe_errors, strict_json_loads
from tests.server.conftest import wait_for

JSON = {"content-type": "application/json"}


def _post_raw(srv, path: str, body: str | bytes):
    return srv.post(path, content=body.encode() if isinstance(body, str) else body, headers=JSON)


@pytest.mark.parametrize("text", ['{"a": NaN}', '{"a": Infinity}', '{"a": -Infinity}', '[1e400]', '{"a": -1e400}',
                                  '{"a": ' + "9" * 400 + "}", '{"a": 9223372036854775808}'])
def test_strict_json_refuses_what_python_accepts(text):
    json.loads(text)  # Python's parser takes all of these (that was the bug)
    with pytest.raises(JsonInputError) as e:
        strict_json_loads(text)
    assert len(str(e.value)) < 120


def test_strict_json_keeps_ordinary_json():
    doc = '{"a": [1, -2, 3.5, 1e300, -9223372036854775808, 9223372036854775807], "b": null, "c": "NaN"}'
    assert strict_json_loads(doc) == json.loads(doc)
    with pytest.raises(JsonInputError):
        strict_json_loads("[" * 100_000)  # nesting: an error, not a RecursionError


@pytest.mark.parametrize("path,body", [
    ("/api/control/filter", '{"name": NaN}'),
    ("/api/control/replay", '{"id": "x", "speed": 1e400}'),
    ("/api/control/device", '{"action": -Infinity}'),
    ("/api/wizards/sessions", '{"kind": "accel", "index": 1e400}'),
    ("/api/wizards/sessions", '{"kind": "accel", "options": {"min_orientations": 1e400}}'),
    ("/api/wizards/sessions", '{"kind": "accel", "options": {"min_orientations": ' + "7" * 400 + "}}"),
])
def test_non_finite_and_huge_numbers_are_422_at_parse_time(shared_server, path, body):
    r = _post_raw(shared_server, path, body)
    assert r.status_code == 422, r.text
    d = r.json()["detail"]
    assert d[0]["type"] == "json_invalid" and d[0]["loc"] == ["body"]
    assert len(r.content) < 400


def test_option_bounds_handle_huge_integers():
    # OverflowError in OptionSpec.check (float() of a 400-digit integer) was a 500
    from server.wizards.catalog import WIZARD_INFO, check_options

    info = WIZARD_INFO["accel"]
    for v in (10 ** 400, -(10 ** 400), float("inf"), float("nan"), 1e300):
        with pytest.raises(ValueError) as e:
            check_options(info, {"min_orientations": v})
        assert len(str(e.value)) < 200


def test_valid_requests_still_work(shared_server):
    r = shared_server.post("/api/control/filter", json={"name": "riekf"})
    assert r.status_code == 200 and r.json()["filter"] == "riekf"


def test_a_large_body_is_413_and_never_echoed(shared_server):
    big = b'{"name": "' + b"x" * (30 << 20) + b'"}'  # 30 MiB: was accepted and echoed in a 31 MB 422
    r = _post_raw(shared_server, "/api/control/filter", big)
    assert r.status_code == 413 and len(r.content) < 300
    assert "limit" in r.json()["detail"]


def test_a_long_string_is_422_without_the_input(shared_server):
    r = shared_server.post("/api/control/filter", json={"name": "x" * 200_000})
    assert r.status_code == 422 and len(r.content) < 1000
    assert "x" * 100 not in r.text
    r = shared_server.post("/api/recordings/start", json={"name": "y" * 5000})
    assert r.status_code == 422 and len(r.content) < 1000


def test_validation_errors_keep_short_inputs_only():
    out = safe_errors([{"loc": ("body", "name"), "msg": "bad", "type": "t", "input": "short"},
                       {"loc": ("body",), "msg": "m" * 10_000, "type": "t", "input": "z" * 10_000},
                       {"loc": ("body",), "msg": "bad", "type": "t", "input": {"a": float("nan")}}])
    assert out[0]["input"] == "short" and "input" not in out[1] and "input" not in out[2]
    assert len(out[1]["msg"]) <= 300
    json.dumps(out, allow_nan=False)


def test_ws_bad_rate_messages_get_an_error_and_the_stream_goes_on(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/pose?rate_hz=50") as ws:
        # a 400-digit rate_hz dropped the connection without a close frame (OverflowError in float())
        for bad in ('{"rate_hz": ' + "9" * 400 + "}", '{"rate_hz": NaN}', '{"rate_hz": 1e400}',
                    '{"rate_hz": ' + "1" * 30 + "}", "x" * 5000):
            ws.send(bad)
            while (m := ws.recv_obj(timeout=10))["type"] in ("pose", "status"):
                pass
            assert m["type"] == "error" and len(m["detail"]) < 300, m
        assert len(ws.objects(3, "pose")) == 3  # still connected, still streaming


def test_ws_connection_limits(live_server):
    srv = live_server(max_websockets_per_client=3, max_websockets=5)
    open_ = [srv.ws("/ws/pose?rate_hz=1") for _ in range(3)]
    try:
        with pytest.raises(InvalidStatus) as e:
            srv.ws("/ws/pose?rate_hz=1")
        assert e.value.response.status_code == 429
        assert "at most 3" in json.loads(e.value.response.body)["detail"]
        open_.pop().close()
        wait_for(lambda: srv.app.state.input_limits.websockets_open == 2, 10, what="the close to count")
        open_.append(srv.ws("/ws/frames?types=imu"))  # a place again (any websocket route counts)
        st = srv.get("/api/status").json()
        assert st["connections"]["refused"]["websockets_per_client"] == 1
        assert st["connections"]["websockets_open"] == 3
    finally:
        for w in open_:
            w.close()


def test_http_requests_per_client_are_capped(live_server, tmp_path):
    rec = tmp_path / "recordings"
    rec.mkdir()
    (rec / "big.bin").write_bytes(b"\x00" * (64 << 20))
    srv = live_server(max_requests_per_client=1)
    # a client that asks for a large download and does not read: its request stays in flight
    raw = socket.create_connection(("127.0.0.1", srv.port))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        raw.sendall(b"GET /api/recordings/big/download HTTP/1.1\r\nhost: 127.0.0.1\r\n"
                    + f"authorization: Bearer {srv.token}\r\n\r\n".encode())
        wait_for(lambda: srv.app.state.input_limits.info()["requests_in_flight"] == 1, 10, what="in flight")
        r = srv.get("/api/status")
        assert r.status_code == 429 and "at most 1" in r.json()["detail"]
    finally:
        raw.close()
    wait_for(lambda: srv.get("/api/status").status_code == 200, 20, what="the slot to free")
