"""XBus message ids, error codes with their meaning, baud-rate codes (MT0101P; ../shared/docs/xbus.md).

A request MID is answered by MID + 1 (its "Ack"), or by an Error message (0x42) with a one-byte code.
"""
from __future__ import annotations

import struct

# --- message ids -------------------------------------------------------------------------------------
REQ_DID = 0x00
DEVICE_ID = 0x01
SET_PERIOD = 0x04  # legacy: sample period in 1/115200 s ticks (u16)
SET_PERIOD_ACK = 0x05
CONFIGURATION_REQ = 0x0C  # legacy ReqConfiguration
CONFIGURATION = 0x0D
GO_TO_MEASUREMENT = 0x10
GO_TO_MEASUREMENT_ACK = 0x11
REQ_FW_REV = 0x12
FIRMWARE_REV = 0x13
SET_BAUDRATE = 0x18
SET_BAUDRATE_ACK = 0x19
REQ_PRODUCT_CODE = 0x1C
PRODUCT_CODE = 0x1D
GO_TO_CONFIG = 0x30
GO_TO_CONFIG_ACK = 0x31
MTDATA = 0x32  # legacy data message
MTDATA2 = 0x36
WAKEUP = 0x3E
WAKEUP_ACK = 0x3F
RESET = 0x40
RESET_ACK = 0x41
ERROR = 0x42
SET_OUTPUT_CONFIGURATION = 0xC0
SET_OUTPUT_CONFIGURATION_ACK = 0xC1
SET_OUTPUT_MODE = 0xD0
SET_OUTPUT_MODE_ACK = 0xD1
SET_OUTPUT_SETTINGS = 0xD2
SET_OUTPUT_SETTINGS_ACK = 0xD3
SET_OUTPUT_SKIP_FACTOR = 0xD4
SET_OUTPUT_SKIP_FACTOR_ACK = 0xD5

MID_NAMES: dict[int, str] = {
    REQ_DID: "ReqDID", DEVICE_ID: "DeviceID", SET_PERIOD: "SetPeriod", SET_PERIOD_ACK: "SetPeriodAck",
    CONFIGURATION_REQ: "ReqConfiguration", CONFIGURATION: "Configuration",
    GO_TO_MEASUREMENT: "GoToMeasurement", GO_TO_MEASUREMENT_ACK: "GoToMeasurementAck",
    REQ_FW_REV: "ReqFWRev", FIRMWARE_REV: "FirmwareRev", SET_BAUDRATE: "SetBaudrate",
    SET_BAUDRATE_ACK: "SetBaudrateAck", REQ_PRODUCT_CODE: "ReqProductCode", PRODUCT_CODE: "ProductCode",
    GO_TO_CONFIG: "GoToConfig", GO_TO_CONFIG_ACK: "GoToConfigAck", MTDATA: "MTData", MTDATA2: "MTData2",
    WAKEUP: "WakeUp", WAKEUP_ACK: "WakeUpAck", RESET: "Reset", RESET_ACK: "ResetAck", ERROR: "Error",
    SET_OUTPUT_CONFIGURATION: "SetOutputConfiguration",
    SET_OUTPUT_CONFIGURATION_ACK: "SetOutputConfigurationAck",
    SET_OUTPUT_MODE: "SetOutputMode", SET_OUTPUT_MODE_ACK: "SetOutputModeAck",
    SET_OUTPUT_SETTINGS: "SetOutputSettings", SET_OUTPUT_SETTINGS_ACK: "SetOutputSettingsAck",
    SET_OUTPUT_SKIP_FACTOR: "SetOutputSkipFactor", SET_OUTPUT_SKIP_FACTOR_ACK: "SetOutputSkipFactorAck",
}


def mid_name(mid: int) -> str:
    return MID_NAMES.get(mid, f"0x{mid:02X}")


# --- error codes (MT0101P, "Error") -------------------------------------------------------------------
ERR_PERIOD_INVALID = 0x03
ERR_MESSAGE_INVALID = 0x04
ERR_TIMER_OVERFLOW = 0x1E
ERR_BAUDRATE_INVALID = 0x20
ERR_PARAMETER_INVALID = 0x21
# code -> (name, meaning, what to do about it)
ERROR_CODES: dict[int, tuple[str, str, str]] = {
    0x03: ("PeriodInvalid", "the sample period sent is out of range",
           "request an output rate the device supports (a divisor of its internal rate)"),
    0x04: ("MessageInvalid", "the message sent is invalid or not allowed in the current state",
           "go to config mode first, and check the message's data length"),
    0x1E: ("TimerOverflow", "the output does not fit in the sample period (timer overflow)",
           "lower the output rate or the number of outputs, or raise the baud rate"),
    0x20: ("BaudrateInvalid", "the requested baud rate is out of range",
           "use one of 9600, 19200, 38400, 57600, 115200, 230400, 460800 or 921600"),
    0x21: ("ParameterInvalid", "a parameter sent is invalid or out of range",
           "check the values in the request against the device's documentation"),
    0x28: ("DeviceError", "the device reported an internal error",
           "power-cycle the device; if it persists, contact the vendor"),
    0x29: ("DataOverflow", "the device's data buffer overflowed: samples were lost",
           "lower the output rate or raise the baud rate"),
    0x2A: ("BufferOverflow", "the device's message buffer overflowed",
           "send requests one at a time and wait for each acknowledgement"),
}


def error_text(code: int) -> str:
    """A sentence naming the error and what to fix, for logs and STATUSTEXT."""
    name, meaning, fix = ERROR_CODES.get(code, (f"Error0x{code:02X}", "an undocumented error", "see MT0101P"))
    return f"device error 0x{code:02X} {name}: {meaning} — {fix}"


# --- baud rates -----------------------------------------------------------------------------------------
BAUD_CODES: dict[int, int] = {  # SetBaudrate code -> bit/s
    0x80: 921600, 0x0A: 921600, 0x00: 460800, 0x01: 230400, 0x02: 115200, 0x03: 76800,
    0x04: 57600, 0x05: 38400, 0x06: 28800, 0x07: 19200, 0x08: 14400, 0x09: 9600,
}
BAUD_TO_CODE: dict[int, int] = {
    921600: 0x80, 460800: 0x00, 230400: 0x01, 115200: 0x02, 76800: 0x03, 57600: 0x04,
    38400: 0x05, 28800: 0x06, 19200: 0x07, 14400: 0x08, 9600: 0x09,
}
# the order a baud search tries, most likely first (the factory default of every MTi is 115200)
BAUD_SEARCH_ORDER: tuple[int, ...] = (115200, 921600, 460800, 230400, 57600, 38400, 19200, 9600)


def baud_code(baudrate: int) -> int:
    try:
        return BAUD_TO_CODE[baudrate]
    except KeyError:
        raise ValueError(
            f"baud rate {baudrate} is not one an MTi supports: use one of {sorted(BAUD_TO_CODE)}"
        ) from None


# --- identification payloads -----------------------------------------------------------------------------
def decode_device_id(data: bytes) -> int:
    if len(data) == 4:
        return struct.unpack(">I", data)[0]
    if len(data) == 8:  # MTi-600 family: 8-byte id
        return struct.unpack(">Q", data)[0]
    raise ValueError(f"DeviceID of {len(data)} bytes: expected 4 or 8")


def decode_firmware(data: bytes) -> str:
    """``major.minor.revision`` (+ ``build N, svn N`` on newer devices)."""
    if len(data) < 3:
        raise ValueError(f"FirmwareRev of {len(data)} bytes: expected at least 3")
    text = f"{data[0]}.{data[1]}.{data[2]}"
    if len(data) >= 11:
        build, svn = struct.unpack_from(">II", data, 3)
        text += f" build {build} rev {svn}"
    return text


def decode_product_code(data: bytes) -> str:
    return data.split(b"\x00", 1)[0].decode("ascii", "replace").strip()


def is_legacy_product(product_code: str) -> bool:
    """MTi / MTi-G (the thesis's generation, MTData 0x32) rather than MTi 1/10/100/600 (MTData2 0x36)."""
    code = product_code.upper()
    if not code.startswith("MTI"):
        return code.startswith("MT") and not code.startswith("MTI")
    rest = code[3:].lstrip("-")
    # "MTi-28A53G35", "MTi-G-28A53G35": legacy; "MTi-G-710", "MTi-300", "MTi-1", "MTi-630": MTData2
    if rest.startswith("G-"):
        rest = rest[2:]
    digits = ""
    for ch in rest:
        if not ch.isdigit():
            break
        digits += ch
    return digits.startswith("28") and len(rest) > 2 and rest[2:3].isalpha()


def encode_output_configuration(entries: list[tuple[int, int]]) -> bytes:
    """SetOutputConfiguration payload: N × (data id u16, rate u16; 0xFFFF = every sample)."""
    return b"".join(struct.pack(">HH", data_id, rate) for data_id, rate in entries)


def decode_output_configuration(data: bytes) -> list[tuple[int, int]]:
    if len(data) % 4:
        raise ValueError(f"output configuration of {len(data)} bytes: expected a multiple of 4")
    return [struct.unpack_from(">HH", data, k) for k in range(0, len(data), 4)]
