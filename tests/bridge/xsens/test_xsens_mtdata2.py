"""MTData2 packets from hand-written bytes (the documented layouts, not our encoder), odd and unknown packets."""
from __future__ import annotations

import struct

import pytest

from bridge.xsens import mtdata2


def _packet(did: int, payload: bytes) -> bytes:
    return struct.pack(">HB", did, len(payload)) + payload


@pytest.mark.parametrize("coord", [mtdata2.ENU, mtdata2.NED, mtdata2.NWU])
@pytest.mark.parametrize(
    "fmt,payload",
    [
        (mtdata2.FLOAT32, struct.pack(">3f", 1.5, -1.5, 0.25)),
        (mtdata2.FLOAT64, struct.pack(">3d", 1.5, -1.5, 0.25)),
        # 12.20: a signed 32-bit integer / 2^20
        (mtdata2.FP1220, bytes.fromhex("00180000" "FFE80000" "00040000")),
        # 16.32: 4 bytes of fraction, then the 2-byte signed integer part (-1.5 = -2 + 0.5)
        (mtdata2.FP1632, bytes.fromhex("80000000" "0001" "80000000" "FFFE" "40000000" "0000")),
    ],
)
def test_every_number_format_in_every_coordinate_system(fmt, payload, coord):
    did = 0x2030 | fmt | coord  # EulerAngles
    (packet,) = mtdata2.parse(_packet(did, payload))
    assert packet.name == "EulerAngles" and packet.value == (1.5, -1.5, 0.25)
    assert mtdata2.number_format(packet.data_id) == fmt and mtdata2.coordinate_system(packet.data_id) == coord
    assert mtdata2.encode_packets([packet]) == _packet(did, payload)


def test_integers_and_composites():
    data = (_packet(0x1020, b"\x12\x34") + _packet(0x1060, bytes.fromhex("0314ED53"))
            + _packet(0xE020, bytes.fromhex("01800007")) + _packet(0xE010, b"\x05")
            + _packet(0x1010, struct.pack(">IHBBBBBB", 121900000, 2019, 1, 20, 13, 47, 24, 55))
            + _packet(0x5042, bytes.fromhex("00000080" "0039" "00000000" "000B")))
    v = mtdata2.decode(data)
    assert v["PacketCounter"] == 0x1234 and v["SampleTimeFine"] == 51703123
    assert v["StatusWord"] == 0x01800007 and v["StatusByte"] == 5
    assert v["UtcTime"] == {"ns": 121900000, "year": 2019, "month": 1, "day": 20, "hour": 13, "minute": 47,
                            "second": 24, "flags": 55}
    assert v["LatLon"] == {"lat": 57 + 0x80 / 2**32, "lon": 11.0}


def test_unknown_and_odd_sized_packets_are_kept_raw_and_the_rest_decoded():
    data = (_packet(0x9990, b"\x01\x02\x03") + _packet(0x4020, b"\x00" * 8)  # Acceleration with 2 numbers
            + _packet(0x8020, struct.pack(">3f", 0.5, 0.25, -1.0)))
    v = mtdata2.decode(data)
    assert v["0x9990"] == b"\x01\x02\x03" and v["0x4020"] == b"\x00" * 8
    assert v["RateOfTurn"] == (0.5, 0.25, -1.0)
    assert mtdata2.encode_packets(mtdata2.parse(data)) == data


def test_a_packet_running_past_the_message_end_is_kept_as_truncated():
    data = _packet(0x1020, b"\x00\x07") + struct.pack(">HB", 0x4020, 12) + b"\x00" * 5
    v = mtdata2.decode(data)
    assert v["PacketCounter"] == 7 and v["Truncated"] == data[5:]
    assert [p.name for p in mtdata2.parse(data)] == ["PacketCounter", "Truncated"]


def test_data_id_names_and_errors():
    assert mtdata2.data_id("Quaternion", "float64", "NED") == 0x2017
    assert mtdata2.data_id("PacketCounter", "float64") == 0x1020  # integers carry no format
    with pytest.raises(ValueError, match="unknown MTData2 packet"):
        mtdata2.data_id("Acceleraton")
