"""The C++ reference implementation as the client: Debian's OpenIGTLink 1.11 example programs
``ReceiveClient`` and ``TrackingDataClient``, built here with the system compiler from the sources
the ``openigtlink-examples`` package ships, against ``libopenigtlink-dev`` (once per machine:
cached under ``~/.cache/oitrack/igtl-cpp``), connect to a running console. They check the CRC (``Unpack(1)``) and print what the C++ library decoded.

Without the two packages the tests skip on a developer machine and fail under CI (``.ci/run``
and ``make test`` as root install them)."""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from fusion import so3
from server.igtl import messages as m
from server.igtl.server import FRESHNESS_CODES
from tests.server.conftest import wait_for
from tests.server.igtl.conftest import NAME, estimates_matching, time_stamps_follow_device_time
from tests.server.igtl.igtl_client import RawClient

EXAMPLES = Path("/usr/share/doc/openigtlink-examples/examples")
SOURCES = {"ReceiveClient": EXAMPLES / "Receiver" / "ReceiveClient.cxx",
           "TrackingDataClient": EXAMPLES / "TrackingData" / "TrackingDataClient.cxx"}
INCLUDE = Path("/usr/include/openigtlink")
NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
ROW = re.compile(rf"^({NUM}), ({NUM}), ({NUM}), ({NUM})$")


@pytest.fixture(scope="module")
def cpp_clients(tmp_path_factory) -> dict[str, Path]:
    missing = [str(p) for p in (*SOURCES.values(), INCLUDE / "igtlTransformMessage.h") if not p.exists()]
    cxx = shutil.which("c++") or shutil.which("g++")
    if missing or cxx is None:
        why = (f"needs Debian's libopenigtlink-dev and openigtlink-examples and a C++ compiler "
               f"(missing: {', '.join(missing) or 'c++'})")
        if os.environ.get("CI"):
            pytest.fail(why + "; .ci/run installs them")
        pytest.skip(why + " (apt-get install libopenigtlink-dev openigtlink-examples)")
    cmd = [cxx, "-O1", "-w", f"-I{INCLUDE}"]
    # built once per machine and library version (like the numba cache): keyed by the sources, the
    # compiler, the command and the installed library
    key = hashlib.sha256(repr(cmd).encode())
    for p in (*SOURCES.values(), Path(os.path.realpath("/usr/lib/libOpenIGTLink.so")), Path(os.path.realpath(cxx))):
        key.update(p.read_bytes() if p.stat().st_size < 50_000_000 else str(p.stat().st_mtime).encode())
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "oitrack" / "igtl-cpp" / key.hexdigest()[:16]
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:
        cache = tmp_path_factory.mktemp("igtl-cpp")

    def build(name: str) -> Path:
        exe = cache / name
        if exe.exists():
            return exe
        tmp = cache / f".{name}.{os.getpid()}"
        p = subprocess.run([*cmd, str(SOURCES[name]), "-o", str(tmp), "-lOpenIGTLink"],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, f"building {name} failed:\n{p.stderr[-3000:]}"
        os.replace(tmp, exe)  # whole or not at all
        return exe

    with ThreadPoolExecutor(2) as ex:
        return dict(zip(SOURCES, ex.map(build, SOURCES)))


class Program:
    """A C++ client as a subprocess; its output (stdout and stderr, line by line) read in a thread."""

    def __init__(self, exe: Path, *args):
        self.proc = subprocess.Popen([str(exe), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, bufsize=1)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def stop(self) -> list[str]:
        self.proc.kill()
        self.proc.wait(10)
        self._t.join(10)
        return list(self.lines)


def _matrices_after(lines: list[str], marker: str) -> list[np.ndarray]:
    """The 4x4 matrices igtl::PrintMatrix printed after each line equal to ``marker``."""
    out = []
    for i, line in enumerate(lines):
        if line.strip() != marker:
            continue
        j = i + 1
        while j < len(lines) and lines[j].strip() != "=============":
            j += 1
        rows = [ROW.match(x.strip()) for x in lines[j + 1:j + 5]]
        if len(rows) == 4 and all(rows):
            out.append(np.array([[float(v) for v in r.groups()] for r in rows]))
    return out


def _check_pose(srv, M) -> float:
    """``M`` (as printed: 6 significant digits) is the pose of one estimate; returns its device time."""
    assert so3.is_rotation(M[:3, :3], tol=1e-5) and np.allclose(M[3], [0, 0, 0, 1])
    hit = estimates_matching(srv, M, tol_mm=5e-6 * max(1.0, np.abs(M[:3, 3]).max()) + 1e-4, tol_R=2e-6)
    assert len(hit) >= 1, f"the C++ client printed a pose no estimate had:\n{M}"
    return float(hit[-1])


def test_cpp_receive_client_decodes_version_1_transforms_and_status(cpp_clients, igtl_srv):
    # a version-2 client at the same time: versions are per client
    v2 = RawClient(igtl_srv.igtl_port)
    q = m.HeaderOnlyMessage("GET_STATUS")
    q.header_version = 2
    v2.send(q)
    prog = Program(cpp_clients["ReceiveClient"], "127.0.0.1", igtl_srv.igtl_port)
    try:
        wait_for(lambda: len(_matrices_after(prog.lines, "Receiving TRANSFORM data type.")) >= 40, 60,
                 what="40 transforms printed by ReceiveClient")
        wait_for(lambda: [x for x in v2.messages("TRANSFORM") if x.header_version == 2], 20, what="v2 transforms")
    finally:
        lines = prog.stop()
        v2.close()
    mats = _matrices_after(lines, "Receiving TRANSFORM data type.")
    t_dev = [_check_pose(igtl_srv, M) for M in mats[:40]]
    # the header time stamps, as the C++ library decoded them: the device instants on the host clock
    stamp = re.compile(r"^Time stamp: (\d+\.\d{9})$")  # (the last line may be cut by the kill)
    stamps = [float(mt.group(1)) for x in lines if (mt := stamp.match(x))]
    i_tr = [i for i, x in enumerate(lines) if x == "Receiving TRANSFORM data type."]
    ts = []
    for i in i_tr[:40]:
        k = max(j for j in range(i) if stamp.match(lines[j]))
        ts.append(float(stamp.match(lines[k]).group(1)))
    assert abs(stamps[0] - time.time()) < 60
    time_stamps_follow_device_time(ts, t_dev)
    # the STATUS messages sent on connecting: the device's, then the body's, each name with its code
    # (a loaded machine may have stalled the fusion thread for a moment: then not OK, code 7)
    codes = [int(x.split(":")[1]) for x in lines if x.startswith(" Code      :")]
    names = [x.split(":", 1)[1].strip() for x in lines if x.startswith(" Error Name:")]
    texts = [x.split(":", 1)[1].strip() for x in lines if x.startswith(" Status    :")]
    device = {"STREAMING": 1, **{k.upper(): int(c) for k, c in FRESHNESS_CODES.items()}}
    body = {"TRACKING": 1, "COASTING": 1, "NO_DATA": 7, "STALE": 7}
    assert device.get(names[0]) == codes[0], (codes, names)
    assert body.get(names[1]) == codes[1], (codes, names)
    assert texts[1].startswith("Tool")


def _tracking_data_run(exe, port) -> list[str]:
    # fps 1000 -> STT_TDATA resolution 1 ms; the example sends STP_TDATA after every 10 messages it
    # reads (of any type), so its TDATA window is its first 10 messages
    prog = Program(exe, "127.0.0.1", port, 1000)
    try:
        def enough():
            ln = prog.lines
            if "Sending STP_TDATA message....." not in ln:
                return False
            k = ln.index("Sending STP_TDATA message.....")
            return sum(1 for x in ln[k:] if x == "Receiving : TRANSFORM") >= 250
        wait_for(enough, 60, what="TrackingDataClient to stop its TDATA and read a second more")
    finally:
        lines = prog.stop()
    assert lines[0] == "Sending STT_TDATA message....."
    # after the answer to the first STP_TDATA no TDATA came any more
    k = lines.index("Sending STP_TDATA message.....")
    rts = [i for i, x in enumerate(lines) if x == "Receiving : RTS_TDATA" and i > k]
    td = [i for i, x in enumerate(lines) if x == "Receiving TDATA data type."]
    assert rts and not [i for i in td if i > rts[0]]
    return lines


def test_cpp_tracking_data_client_start_and_stop(cpp_clients, igtl_srv):
    # On a loaded machine the console may send the example's 10 messages (estimates that waited
    # for the CPU go out together) before it reads the STT_TDATA that came right after connecting:
    # then that run sees no TDATA at all. The stop is checked in every run, the TDATA in one.
    for _ in range(5):
        lines = _tracking_data_run(cpp_clients["TrackingDataClient"], igtl_srv.igtl_port)
        td = [i for i, x in enumerate(lines) if x == "Receiving TDATA data type."]
        if td:
            break
    assert td, "no TDATA in 5 runs"
    names = [x.split(":", 1)[1].strip() for x in lines if x.startswith(" Name       :")]
    types = [x.split(":", 1)[1].strip() for x in lines if x.startswith(" Type       :")]
    assert set(names) == {NAME} and set(types) == {"2"}
    mats = _matrices_after(lines, "Matrix :")
    assert len(mats) == len(td)
    for M in mats:
        _check_pose(igtl_srv, M)
