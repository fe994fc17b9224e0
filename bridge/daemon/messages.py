"""The messages the bridge sends, built from the estimator's plain types (../shared/docs/mavlink.md).

ATTITUDE (30) and ATTITUDE_QUATERNION (31) carry the same estimate: NED from FRD body, ZYX Euler angles
in −π..π, the bias-corrected body rates, and the same ``time_boot_ms`` (ms since the daemon started,
taken when the sample arrived). HEARTBEAT announces a non-autopilot onboard component
(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) or, in standalone mode, a generic autopilot so that a
ground station with no vehicle shows the attitude. STATUSTEXT longer than 50 characters is split into
chunks with a common ``id`` (MAVLink 2 extension fields).
"""
from __future__ import annotations

import math

from estimators.angles import wrap_pi as _wrap_pi  # the code base's one angle wrap

MAV_TYPE_GENERIC = 0
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_STATE_BOOT = 1
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_POWEROFF = 7

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6

STATUSTEXT_LEN = 50
_REPR_OFFSET_UNUSED = [0.0, 0.0, 0.0, 0.0]



def attitude(dialect, time_boot_ms: int, att):
    """ATTITUDE (30) from an ``estimators.base.Attitude``."""
    r, p, y = (float(v) for v in att.euler_rpy_rad)
    wx, wy, wz = (float(v) for v in att.rates_rad_s)
    return dialect.MAVLink_attitude_message(time_boot_ms & 0xFFFFFFFF, _wrap_pi(r), _wrap_pi(p), _wrap_pi(y),
                                            wx, wy, wz)


def attitude_quaternion(dialect, time_boot_ms: int, att):
    """ATTITUDE_QUATERNION (31): q1..q4 = w, x, y, z (NED from FRD body); repr_offset_q unused."""
    w, x, y, z = (float(v) for v in att.quat_wxyz)
    if w < 0.0:  # one hemisphere on the wire; q and −q are the same rotation
        w, x, y, z = -w, -x, -y, -z
    wx, wy, wz = (float(v) for v in att.rates_rad_s)
    return dialect.MAVLink_attitude_quaternion_message(time_boot_ms & 0xFFFFFFFF, w, x, y, z, wx, wy, wz,
                                                       _REPR_OFFSET_UNUSED)


def attitude_pair(dialect, time_boot_ms: int, att):
    """(ATTITUDE_QUATERNION, ATTITUDE) of one estimate, or None when it holds a NaN or an infinity.

    The hot path: one conversion of the arrays to Python floats for both messages."""
    w, x, y, z = att.quat_wxyz.tolist()
    r, p, yaw = att.euler_rpy_rad.tolist()
    wx, wy, wz = att.rates_rad_s.tolist()
    if not math.isfinite(w + x + y + z + r + p + yaw + wx + wy + wz):
        return None
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    tb = time_boot_ms & 0xFFFFFFFF
    return (dialect.MAVLink_attitude_quaternion_message(tb, w, x, y, z, wx, wy, wz, _REPR_OFFSET_UNUSED),
            dialect.MAVLink_attitude_message(tb, _wrap_pi(r), _wrap_pi(p), _wrap_pi(yaw), wx, wy, wz))


def heartbeat(dialect, system_status: int, standalone: bool):
    if standalone:
        return dialect.MAVLink_heartbeat_message(MAV_TYPE_GENERIC, MAV_AUTOPILOT_GENERIC,
                                                 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, system_status, 3)
    return dialect.MAVLink_heartbeat_message(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                             system_status, 3)


def statustexts(dialect, severity: int, text: str, text_id: int) -> list:
    """One STATUSTEXT, or several chunks sharing ``text_id`` (1..65535) when the text exceeds 50 bytes."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= STATUSTEXT_LEN:
        return [dialect.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")  # the last chunk must carry the terminating NUL
    return [dialect.MAVLink_statustext_message(severity, c, text_id & 0xFFFF or 1, i) for i, c in enumerate(chunks)]


def acf_status(dialect, time_boot_ms: int, diagnostics: dict, samples_received: int, samples_missing: int,
               gap_events: int, rejected_unsigned: int):
    """ACF_STATUS (43100, acf.xml) from ``Estimator.diagnostics()`` and the daemon's counters."""
    initialised = bool(diagnostics.get("initialised", True))
    disturbed = bool(diagnostics.get("observer_disturbed", False))
    state = 0 if not initialised else (2 if disturbed else 1)
    ext = float(diagnostics.get("external_acceleration", 0.0) or 0.0)
    bias = diagnostics.get("gyro_bias_rad_s", (0.0, 0.0, 0.0))
    bias = [float(b) if math.isfinite(float(b)) else 0.0 for b in bias][:3] + [0.0] * max(0, 3 - len(bias))
    branch = int(diagnostics.get("gimbal_branch", 0) or 0)
    return dialect.MAVLink_acf_status_message(
        time_boot_ms & 0xFFFFFFFF, state, 1 if disturbed else 0, ext if math.isfinite(ext) else 0.0,
        max(-128, min(127, branch)), bias, samples_received & 0xFFFFFFFF, samples_missing & 0xFFFFFFFF,
        min(gap_events, 0xFFFF), rejected_unsigned & 0xFFFFFFFF,
    )
