"""OpenIGTLink message layouts against the C headers' sizes and offsets (igtl_status.h, igtl_tdata.h),
pyigtl's own TRANSFORM and its version-2 framing, and bad input."""
import struct

import numpy as np
import pytest
from pyigtl.messages import CRC64, MessageBase, TransformMessage
from scipy.spatial.transform import Rotation

from server.igtl import messages as m


def _split(raw: bytes):
    fields = m.parse_header(raw[:m.HEADER_SIZE])
    body = raw[m.HEADER_SIZE:]
    assert fields["body_size"] == len(body)
    return fields, body


def _pose():
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    M[:3, 3] = [12.5, -40.25, 930.0]
    return M


def test_status_layout_and_round_trip():
    raw = m.StatusMessage(m.Code.TIME_OUT, -3, "NO_DATA", "no estimate for 0.30 s", timestamp=1.5e9,
                          device_name="Tracker").pack()
    fields, body = _split(raw)
    assert fields["message_type"] == "STATUS" and fields["device_name"] == "Tracker"
    assert len(body) == 30 + len("no estimate for 0.30 s") + 1 and body[-1:] == b"\0"  # IGTL_STATUS_HEADER_SIZE + NUL
    assert struct.unpack(">H", body[0:2])[0] == 7 and struct.unpack(">q", body[2:10])[0] == -3
    assert body[10:30].rstrip(b"\0") == b"NO_DATA"
    back = m.decode(fields, body)
    assert (back.code, back.subcode, back.error_name, back.status_string) == (7, -3, "NO_DATA", "no estimate for 0.30 s")
    assert back.timestamp == pytest.approx(1.5e9, abs=1e-6)


def test_tdata_elements_carry_the_transform_layout():
    M = _pose()
    raw = m.TrackingDataMessage([("ToolToTracker", M), ("ToolTipToTracker", M)], timestamp=10.0,
                                device_name="TDATA_2Elem").pack()
    fields, body = _split(raw)
    assert len(body) == 2 * 70  # IGTL_TDATA_ELEMENT_SIZE
    assert body[0:20].rstrip(b"\0") == b"ToolToTracker" and body[20] == 2 and body[21] == 0  # TYPE_6D, reserved
    tr = TransformMessage(M, timestamp=10.0, device_name="ToolToTracker").pack()
    assert body[22:70] == tr[m.HEADER_SIZE:]  # the 12 floats exactly as pyigtl's TRANSFORM packs them
    back = m.decode(fields, body)
    assert [n for n, _ in back.elements] == ["ToolToTracker", "ToolTipToTracker"]
    assert np.allclose(back.elements[1][1], M, atol=1e-3)


def test_stt_rts_and_header_only_queries():
    fields, body = _split(m.StartTrackingDataMessage(40, "Patient", device_name="TDataClient").pack())
    assert fields["message_type"] == "STT_TDATA" and len(body) == 36  # IGTL_STT_TDATA_SIZE
    back = m.decode(fields, body)
    assert back.resolution_ms == 40 and back.coordinate_name == "Patient"
    fields, body = _split(m.RtsTrackingDataMessage(1).pack())
    assert len(body) == 1 and m.decode(fields, body).status == 1
    fields, body = _split(m.HeaderOnlyMessage("GET_TRANS", device_name="ToolToTracker").pack())
    assert body == b"" and m.decode(fields, body).message_type == "GET_TRANS"
    with pytest.raises(ValueError, match="longer than 12"):
        m.HeaderOnlyMessage("GET_TRANSFORM")


def test_a_cut_13_character_query_name_is_understood():
    msg = m.HeaderOnlyMessage("GET_TRANSFOR", device_name="ToolToTracker")
    fields, body = _split(msg.pack())
    assert m.decode(fields, body).message_type == "GET_TRANS"


def test_version_2_metadata_round_trip_through_pyigtl():
    msg = TransformMessage(_pose(), timestamp=5.25, device_name="ToolToTracker")
    msg.header_version = 2
    msg.metadata = {"TransformStatus": "OK", "PoseCovariance": " ".join(["0.25"] * 36)}
    fields, body = _split(msg.pack())
    assert fields["header_version"] == 2
    back = m.decode(fields, body)
    assert back.metadata["TransformStatus"] == "OK" and len(back.metadata["PoseCovariance"].split()) == 36
    assert np.allclose(back.matrix, _pose(), atol=1e-3)
    st = m.StatusMessage(m.Code.OK, 0, "TRACKING", "Tool tracking", device_name="Tool")
    st.header_version = 2
    fields, body = _split(st.pack())
    assert m.decode(fields, body).status_string == "Tool tracking"


def test_bad_input_gives_a_clear_error():
    raw = m.StatusMessage(m.Code.OK, 0, "X", "fine", device_name="Tracker").pack()
    fields, body = _split(raw)
    with pytest.raises(m.BadMessage, match="wrong CRC") as e:
        m.decode(fields, body[:-1] + b"!")
    assert e.value.code == m.Code.CHECKSUM_ERROR and e.value.device_name == "Tracker"
    short = body[:12]
    fields["crc"] = CRC64(short)
    with pytest.raises(m.BadMessage, match="STATUS body"):
        m.decode(fields, short)
    tdata = m.TrackingDataMessage([("A", np.eye(4))]).pack()
    f2, b2 = _split(tdata)
    f2["crc"] = CRC64(b2[:-3])
    with pytest.raises(m.BadMessage, match="70-byte"):
        m.decode(f2, b2[:-3])
    with pytest.raises(m.BadMessage, match="header of 10 bytes"):
        m.parse_header(b"0123456789")
    with pytest.raises(m.BadMessage, match="unreadable header"):
        m.parse_header(b"\x00\x01" + b"\xff" * 56)


def test_header_crc_field_is_read():
    raw = m.StatusMessage(m.Code.OK, device_name="Tracker").pack()
    fields = m.parse_header(raw[:m.HEADER_SIZE])
    assert fields["crc"] == CRC64(raw[m.HEADER_SIZE:])
    assert MessageBase.IGTL_HEADER_SIZE == m.HEADER_SIZE == 58
