"""Every recorded MTi-G-710 frame decodes to exactly the values of its output.golden, frame for frame."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from xsens_golden import read_messages_golden, read_output_golden, recording_dirs

from bridge.xsens import codec, mtdata2

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "xsens"


def _utc_text(v: dict) -> str:
    text = f"{v['year']:04d}-{v['month']:02d}-{v['day']:02d}T{v['hour']:02d}:{v['minute']:02d}:{v['second']:02d}"
    if v["ns"]:
        text += "." + f"{v['ns']:09d}".rstrip("0")
    return text + "Z"


def _same_number(ours: float, text: str, fmt: int) -> bool:
    if fmt == mtdata2.FLOAT32:
        return np.float32(ours) == np.float32(float(text))
    return ours == float(text)  # fixed point and float64: the exact float64 (Go prints the shortest repr)


def check_packet(packet: mtdata2.Packet, golden: dict) -> None:
    name = golden["name"]
    assert packet.name == name, (packet, golden)
    if golden["format"] is not None:
        assert mtdata2.number_format(packet.data_id) == golden["format"], (packet, golden)
    if golden["coord"] is not None:
        assert mtdata2.coordinate_system(packet.data_id) == golden["coord"], (packet, golden)
    values = golden["values"]
    v = packet.value
    if name == "UtcTime":
        assert _utc_text(v) == values[0][1]
    elif name in ("StatusWord", "StatusByte"):
        assert v == int(values[0][1], 2)
    elif name in ("PacketCounter", "SampleTimeFine", "SampleTimeCoarse", "BaroPressure"):
        assert v == int(values[0][1])
    elif name in ("GnssPvtData", "GnssSatInfo"):
        lower = {k.lower(): val for k, val in v.items()}
        for key, text in values:
            assert lower[key.lower()] == int(text), (name, key)
    elif name == "LatLon":
        for key, text in values:
            assert _same_number(v[key.lower()], text, golden["format"]), (name, key, v, text)
    else:
        nums = v if isinstance(v, tuple) else (v,)
        assert len(nums) == len(values), (packet, golden)
        for ours, (_, text) in zip(nums, values):
            assert _same_number(ours, text, golden["format"]), (name, ours, text)


def check_recording(folder: Path) -> int:
    stream = (folder / "output.bin").read_bytes()
    frames = codec.FrameParser().feed(stream)
    golden_frames = read_output_golden(folder / "output.golden")
    messages = read_messages_golden(folder / "messages.golden")
    assert len(frames) == len(golden_frames) == len(messages)
    for frame, golden, raw in zip(frames, golden_frames, messages):
        assert codec.encode_frame(frame) == raw
        assert frame.mid == 0x36
        packets = mtdata2.parse(frame.data)
        assert [p.name for p in packets] == [g["name"] for g in golden]
        for packet, g in zip(packets, golden):
            check_packet(packet, g)
    return len(frames)


@pytest.mark.parametrize("folder", recording_dirs(FIXTURES, require=True), ids=lambda p: p.name)
def test_fixture_recording_decodes_to_golden(folder):
    assert check_recording(folder) == 100


def test_shared_recordings_decode_to_golden(shared_dir):
    folders = recording_dirs(shared_dir / "data" / "xsens")
    assert folders, "no recordings under ../shared/data/xsens"
    for folder in folders:
        assert check_recording(folder) > 0


@pytest.mark.parametrize("folder", recording_dirs(FIXTURES, require=True), ids=lambda p: p.name)
def test_reencoding_reproduces_the_recorded_bytes(folder):
    """decode -> encode gives back every frame byte for byte (the emulator's frames are the device's)."""
    stream = (folder / "output.bin").read_bytes()
    out = b"".join(mtdata2.encode_frame(mtdata2.parse(f.data)) for f in codec.FrameParser().feed(stream))
    assert out == stream


def test_output_configuration_matches_its_golden():
    from bridge.xsens.messages import decode_output_configuration

    for folder in recording_dirs(FIXTURES, require=True):
        entries = decode_output_configuration((folder / "outputconfig.bin").read_bytes())
        golden = [p for frame in read_output_golden(folder / "outputconfig.golden") for p in frame]
        assert len(entries) == len(golden)
        for (did, rate), g in zip(entries, golden):
            assert mtdata2.packet_name(did) == g["name"]
            text = g["values"][0][1]
            assert rate == (0xFFFF if text == "Max" else int(text.split()[0]))
