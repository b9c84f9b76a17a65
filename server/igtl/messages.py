"""OpenIGTLink message types the console speaks, on pyigtl's message classes.

pyigtl (PyPI) packs the 58-byte header, the version-2 extended header, the metadata
and the CRC-64 (:class:`pyigtl.MessageBase`), and has ``TRANSFORM``. The types it
lacks are subclasses here that add only their body layout, taken from the
OpenIGTLink C headers (``igtl_status.h``, ``igtl_tdata.h``; all big-endian):

| type | body |
|---|---|
| ``STATUS`` | ``u16 code, i64 subcode, char[20] error_name, status string + NUL`` (30 + n + 1 bytes) |
| ``TDATA`` | per element ``char[20] name, u8 type, u8 reserved, f32[12]`` (70 bytes; the 12 floats as ``TRANSFORM``) |
| ``STT_TDATA`` | ``i32 resolution_ms, char[32] coordinate name`` (36 bytes) |
| ``STP_TDATA``, ``GET_TRANS``, ``GET_STATUS`` | empty |
| ``RTS_TDATA`` | ``i8 status`` (0 = success, 1 = error) |

The type field has 12 characters: the query for a transform is ``GET_TRANS`` (as the
C++ library's ``GetTransformMessage``); ``GET_TRANSFOR`` (a 13-character name cut by a
client) is read as the same query.

Status codes are those of ``igtl_status.h``; the ones the console sends are named in
:class:`Code`.
"""
from __future__ import annotations

import struct
from enum import IntEnum

import numpy as np
from pyigtl.messages import CRC64, MessageBase, TransformMessage, message_type_to_class_constructor

HEADER_SIZE = MessageBase.IGTL_HEADER_SIZE  # 58
EXT_HEADER_SIZE = 12
NAME_LEN = 20  # device names, TDATA element names
STATUS_HEADER_SIZE = 30
TDATA_ELEMENT_SIZE = 70
STT_TDATA_SIZE = 36


class Code(IntEnum):
    """``igtl_status.h`` codes used here."""

    INVALID = 0
    OK = 1
    UNKNOWN_ERROR = 2
    NOT_FOUND = 4
    TIME_OUT = 7
    OVERFLOW = 8
    CHECKSUM_ERROR = 9
    ILLEGAL_INSTRUCTION = 12
    NOT_READY = 13
    DISABLED = 15
    NOT_PRESENT = 16
    SHUT_DOWN = 19


TDATA_TYPE_6D = 2


def _name(s: str, n: int) -> bytes:
    return s.encode("ascii", "replace")[:n]


def _cstr(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("ascii", "replace")


def matrix_floats(M: np.ndarray) -> tuple[float, ...]:
    """The 12 floats of ``TRANSFORM`` / ``TDATA``: rotation column by column, then the translation."""
    M = np.asarray(M, dtype=float)
    return (M[0, 0], M[1, 0], M[2, 0], M[0, 1], M[1, 1], M[2, 1], M[0, 2], M[1, 2], M[2, 2],
            M[0, 3], M[1, 3], M[2, 3])


_F12 = struct.Struct(">12f")
_STATUS = struct.Struct(">Hq20s")
_TDATA_EL = struct.Struct(">20sBB12f")
_STT = struct.Struct(">i32s")


class StatusMessage(MessageBase):
    """``STATUS``: a code, a sub-code, a short error name and a message."""

    def __init__(self, code: int = Code.OK, subcode: int = 0, error_name: str = "", status_string: str = "",
                 timestamp=None, device_name=None):
        super().__init__(timestamp=timestamp, device_name=device_name)
        self._message_type = "STATUS"
        self.code = int(code)
        self.subcode = int(subcode)
        self.error_name = error_name
        self.status_string = status_string
        self._valid_message = True

    def content_asstring(self):
        return f"Code: {self.code}, subcode: {self.subcode}, error name: {self.error_name}, status: {self.status_string}"

    def _pack_content(self):
        return (_STATUS.pack(self.code, self.subcode, _name(self.error_name, 20))
                + self.status_string.encode("utf-8", "replace") + b"\0")

    def _unpack_content(self, content):
        if len(content) < STATUS_HEADER_SIZE:
            raise ValueError(f"STATUS body of {len(content)} bytes (at least {STATUS_HEADER_SIZE})")
        self.code, self.subcode, name = _STATUS.unpack(content[:STATUS_HEADER_SIZE])
        self.error_name = _cstr(name)
        self.status_string = content[STATUS_HEADER_SIZE:].split(b"\0", 1)[0].decode("utf-8", "replace")


class TrackingDataMessage(MessageBase):
    """``TDATA``: ``elements`` = list of ``(name, 4x4 matrix)`` (type 6D)."""

    def __init__(self, elements=None, timestamp=None, device_name=None):
        super().__init__(timestamp=timestamp, device_name=device_name)
        self._message_type = "TDATA"
        self.elements: list[tuple[str, np.ndarray]] = list(elements or [])
        self._valid_message = True

    def content_asstring(self):
        return "\n".join(f"{n}: {np.asarray(m).tolist()}" for n, m in self.elements)

    def _pack_content(self):
        return b"".join(_TDATA_EL.pack(_name(n, NAME_LEN), TDATA_TYPE_6D, 0, *matrix_floats(m))
                        for n, m in self.elements)

    def _unpack_content(self, content):
        if len(content) % TDATA_ELEMENT_SIZE:
            raise ValueError(f"TDATA body of {len(content)} bytes is not a whole number of 70-byte elements")
        self.elements = []
        for k in range(0, len(content), TDATA_ELEMENT_SIZE):
            name, _typ, _res, *v = _TDATA_EL.unpack(content[k:k + TDATA_ELEMENT_SIZE])
            M = np.eye(4)
            M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = v[0:3], v[3:6], v[6:9], v[9:12]
            self.elements.append((_cstr(name), M))


class StartTrackingDataMessage(MessageBase):
    """``STT_TDATA``: stream ``TDATA`` at most every ``resolution_ms`` (0: every estimate)."""

    def __init__(self, resolution_ms: int = 0, coordinate_name: str = "", timestamp=None, device_name=None):
        super().__init__(timestamp=timestamp, device_name=device_name)
        self._message_type = "STT_TDATA"
        self.resolution_ms = int(resolution_ms)
        self.coordinate_name = coordinate_name
        self._valid_message = True

    def _pack_content(self):
        return _STT.pack(self.resolution_ms, _name(self.coordinate_name, 32))

    def _unpack_content(self, content):
        if len(content) < STT_TDATA_SIZE:
            raise ValueError(f"STT_TDATA body of {len(content)} bytes ({STT_TDATA_SIZE} expected)")
        self.resolution_ms, name = _STT.unpack(content[:STT_TDATA_SIZE])
        self.coordinate_name = _cstr(name)


class RtsTrackingDataMessage(MessageBase):
    """``RTS_TDATA``: the answer to ``STT_TDATA`` / ``STP_TDATA`` (0 = success)."""

    def __init__(self, status: int = 0, timestamp=None, device_name=None):
        super().__init__(timestamp=timestamp, device_name=device_name)
        self._message_type = "RTS_TDATA"
        self.status = int(status)
        self._valid_message = True

    def _pack_content(self):
        return struct.pack(">b", self.status)

    def _unpack_content(self, content):
        self.status = struct.unpack(">b", content[:1])[0] if content else 0


class HeaderOnlyMessage(MessageBase):
    """A message without a body (queries: ``GET_TRANS``, ``GET_STATUS``, ``STP_TDATA``, ...)."""

    def __init__(self, message_type: str, timestamp=None, device_name=None):
        super().__init__(timestamp=timestamp, device_name=device_name)
        if len(message_type) > 12:
            raise ValueError(f"message type {message_type!r} is longer than 12 characters")
        self._message_type = message_type
        self._valid_message = True


MESSAGE_CLASSES = {
    "TRANSFORM": TransformMessage,
    "STATUS": StatusMessage,
    "TDATA": TrackingDataMessage,
    "STT_TDATA": StartTrackingDataMessage,
    "RTS_TDATA": RtsTrackingDataMessage,
}
QUERY_ALIASES = {"GET_TRANSFOR": "GET_TRANS"}


class BadMessage(ValueError):
    """A message that cannot be read (the reason is the text); ``device_name`` for the reply."""

    def __init__(self, message: str, code: Code = Code.UNKNOWN_ERROR, device_name: str = ""):
        super().__init__(message)
        self.code = code
        self.device_name = device_name


def parse_header(header: bytes) -> dict:
    """The header fields (pyigtl's reader) plus ``crc``; BadMessage for an unreadable header."""
    if len(header) != HEADER_SIZE:
        raise BadMessage(f"header of {len(header)} bytes ({HEADER_SIZE} expected)")
    try:
        fields = MessageBase.parse_header(header)
    except (UnicodeDecodeError, struct.error) as e:
        raise BadMessage(f"unreadable header: {e}") from None
    fields["crc"] = struct.unpack(">Q", header[50:58])[0]
    return fields


def decode(fields: dict, body: bytes) -> MessageBase:
    """A received message from its header fields and body (CRC checked; BadMessage if wrong).

    Types without a class here are returned as :class:`HeaderOnlyMessage` of that type
    (their body, if any, is not interpreted)."""
    name = fields.get("device_name", "")
    if CRC64(body) != fields["crc"]:
        raise BadMessage(f"{fields['message_type']} from the client has a wrong CRC-64", Code.CHECKSUM_ERROR, name)
    mtype = QUERY_ALIASES.get(fields["message_type"], fields["message_type"])
    cls = MESSAGE_CLASSES.get(mtype)
    msg = cls() if cls is not None else HeaderOnlyMessage(mtype)
    try:
        if fields["header_version"] >= 2 and len(body) < EXT_HEADER_SIZE:
            raise ValueError("version-2 body shorter than its extended header")
        if cls is None:  # keep the type; read the header (and v2 metadata) only
            MessageBase.unpack(msg, fields, body)
            msg._message_type = mtype
        else:
            msg.unpack(fields, body)
    except (ValueError, TypeError, struct.error, IndexError, UnicodeDecodeError) as e:
        raise BadMessage(f"{mtype} body cannot be read: {e}", Code.UNKNOWN_ERROR, name) from None
    return msg


def register_with_pyigtl() -> None:
    """Let pyigtl's own client decode these types too (tests and tools; the server does not need it)."""
    for k, cls in MESSAGE_CLASSES.items():
        message_type_to_class_constructor.setdefault(k, cls)


__all__ = ["Code", "StatusMessage", "TrackingDataMessage", "StartTrackingDataMessage", "RtsTrackingDataMessage",
           "HeaderOnlyMessage", "TransformMessage", "BadMessage", "parse_header", "decode", "matrix_floats",
           "HEADER_SIZE", "NAME_LEN", "register_with_pyigtl"]
