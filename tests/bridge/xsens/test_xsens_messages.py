"""Message helpers: device generations, error meanings, baud codes, identification payloads."""
from __future__ import annotations

import struct

import pytest

from bridge.xsens import messages as xm


@pytest.mark.parametrize("code,legacy", [
    ("MTi-28A53G35", True), ("MTi-G-28A53G35", True), ("MTx-49A53G25", True),
    ("MTi-G-710-2A8G4", False), ("MTi-300-2A8G4", False), ("MTi-1-8A7G6", False), ("MTi-630", False),
    ("MTi-100", False),
])
def test_device_generation_from_the_product_code(code, legacy):
    assert xm.is_legacy_product(code) is legacy


def test_error_texts_name_the_error_and_the_fix():
    assert xm.error_text(0x1E).startswith("device error 0x1E TimerOverflow")
    assert "lower the output rate" in xm.error_text(0x1E)
    assert "go to config mode first" in xm.error_text(0x04)
    assert "undocumented" in xm.error_text(0x99)


def test_baud_codes_of_the_protocol_document():
    for code, baud in {0x80: 921600, 0x0A: 921600, 0x00: 460800, 0x01: 230400, 0x02: 115200, 0x04: 57600,
                       0x09: 9600}.items():
        assert xm.BAUD_CODES[code] == baud
    assert xm.BAUD_CODES[xm.baud_code(115200)] == 115200
    with pytest.raises(ValueError, match="not one an MTi supports"):
        xm.baud_code(100000)


def test_identification_payloads():
    assert xm.decode_device_id(struct.pack(">I", 0x03782A5B)) == 0x03782A5B
    assert xm.decode_firmware(bytes((1, 8, 2))) == "1.8.2"
    assert xm.decode_firmware(bytes((1, 8, 2)) + struct.pack(">II", 47, 53476)) == "1.8.2 build 47 rev 53476"
    assert xm.decode_product_code(b"MTi-G-710-2A8G4\x00\x00 ") == "MTi-G-710-2A8G4"
    entries = [(0x1020, 0xFFFF), (0x4020, 100)]
    assert xm.decode_output_configuration(xm.encode_output_configuration(entries)) == entries
    with pytest.raises(ValueError):
        xm.decode_device_id(b"\x01\x02")
