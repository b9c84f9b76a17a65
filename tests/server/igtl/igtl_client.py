"""A plain-socket OpenIGTLink client for the tests: reads every message in a thread, keeps them in order.

Messages are framed by the 58-byte header and decoded with pyigtl's classes (TRANSFORM) and
``server.igtl.messages`` (STATUS, TDATA, RTS_TDATA; their layouts are checked against the C
library's sizes and by the C++ clients in ``test_igtl_cpp.py``).
"""
from __future__ import annotations

import socket
import threading
import time

from server.igtl import messages as m


class RawClient:
    def __init__(self, port: int, host: str = "127.0.0.1", read: bool = True, rcvbuf: int | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.connect((host, port))
        self.msgs: list[tuple[float, object]] = []  # (host time received, message)
        self.closed = threading.Event()
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._thread = None
        if read:
            self._thread = threading.Thread(target=self._run, daemon=True, name="test-igtl-client")
            self._thread.start()

    def _recv_exact(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("closed by the server")
            buf += chunk
        return bytes(buf)

    def _run(self) -> None:
        try:
            while True:
                header = self._recv_exact(m.HEADER_SIZE)
                fields = m.parse_header(header)
                body = self._recv_exact(fields["body_size"]) if fields["body_size"] else b""
                msg = m.decode(fields, body)
                with self._lock:
                    self.msgs.append((time.monotonic(), msg))
        except (ConnectionError, OSError) as e:
            self.error = e
        except Exception as e:  # noqa: BLE001 - a decoding failure is a test failure, keep it
            self.error = e
        finally:
            self.closed.set()

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack())

    def messages(self, mtype: str | None = None, name: str | None = None) -> list:
        with self._lock:
            out = [msg for _, msg in self.msgs]
        return [x for x in out if (mtype is None or x.message_type == mtype) and (name is None or x.device_name == name)]

    def count(self) -> int:
        with self._lock:
            return len(self.msgs)

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        if self._thread is not None:
            self._thread.join(5)
