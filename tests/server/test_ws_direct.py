"""The fan-out's frames (server.ws_direct) against an independent parser (the websockets library's
sans-I/O client), and the direct path in use on the real server."""
from __future__ import annotations

import pytest
from websockets.frames import Opcode
from websockets.protocol import State
from websockets.client import ClientProtocol
from websockets.server import ServerProtocol
from websockets.uri import parse_uri

from server.ws_direct import text_frame
from tests.server.conftest import wait_for


def _open_client() -> ClientProtocol:
    """A sans-I/O websockets client after a real handshake with a sans-I/O websockets server."""
    client = ClientProtocol(parse_uri("ws://x/"), max_size=None)
    server = ServerProtocol()
    request = client.connect()
    client.send_request(request)
    server.receive_data(b"".join(client.data_to_send()))
    server.send_response(server.accept(server.events_received()[0]))
    client.receive_data(b"".join(server.data_to_send()))
    assert client.state is State.OPEN
    client.events_received()  # the handshake response
    return client


@pytest.mark.parametrize("n", [0, 1, 125, 126, 1300, 65535, 65536, 200_000])
def test_text_frame_parses_as_one_final_text_frame(n):
    client = _open_client()
    payload = ("é" * (n // 2) + "a" * (n % 2)).encode()
    client.receive_data(text_frame(payload) + text_frame(b'{"a":1}'))
    frames = client.events_received()
    assert [f.opcode for f in frames] == [Opcode.TEXT, Opcode.TEXT]
    assert frames[0].fin and frames[0].data == payload and frames[1].data == b'{"a":1}'
    assert client.parser_exc is None


def test_clients_are_served_by_the_direct_path_and_get_every_estimate(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/pose") as a, srv.ws("/ws/pose") as b:
        pa, pb = a.objects(200, "pose"), b.objects(200, "pose")
        seqs = [m["seq"] for m in pa]
        assert seqs == list(range(seqs[0], seqs[0] + 200))  # every estimate, in order
        assert [m["seq"] for m in pb] == list(range(pb[0]["seq"], pb[0]["seq"] + 200))
        peer = "%s:%d" % a.socket.getsockname()[:2]

        def mine():
            return next(c for c in srv.get("/api/status").json()["clients"]["pose"] if c["peer"] == peer)
        wait_for(lambda: mine()["direct"] > 0, 120, what="direct writes")
        c = mine()
        # the direct path served this client and nothing was dropped; how much of the traffic it takes
        # depends on the machine's load (a loaded event loop queues more), which bench.latency reports
        assert c["direct"] > 0 and c["dropped"] == 0
