"""The status microservices: HEARTBEAT (in and out), STATUSTEXT, ACF_STATUS; the autopilot on the link.

HEARTBEAT out announces, at 1 Hz:
- the bridge itself, on the vehicle's system id: an onboard component (MAV_TYPE_ONBOARD_CONTROLLER,
  MAV_AUTOPILOT_INVALID), or in ``standalone`` mode a generic autopilot so that a ground station with no
  vehicle shows the attitude;
- while the monitoring stream runs under its own system id (an autopilot is on the link, see
  ``telemetry``), a second one from that id as a generic autopilot (component 1), so that QGroundControl or
  MAVSDK shows the bridge as a vehicle of its own with the ACF's attitude.

``system_state`` says BOOT while the estimator's kernels compile (whatever that takes) and until the
first sample or 10 s after the kernels were ready, STANDBY until the estimator is aligned, ACTIVE while
samples flow, CRITICAL when they stopped or the port failed.

HEARTBEAT in: ``AutopilotWatch`` notes an autopilot on the bridge's own system id (a heartbeat whose
``autopilot`` is not MAV_AUTOPILOT_INVALID, from a component other than ours) and forgets it after 5 s of
silence.

STATUSTEXT longer than 50 characters is split into chunks sharing an ``id`` (MAVLink 2 extension fields).
ACF_STATUS (acf.xml) carries the estimator's diagnostics (observer state, external acceleration, the gyro bias
and, as MAVLink 2 extensions, the rest and magnetic-disturbance flags and the bias's 1σ) and the daemon's
counters; every field is clamped into its wire type (``wire.f32`` / ``wire.clamp_int``) because its values
come from sensor data.
"""
from __future__ import annotations

import logging
import math

from .wire import clamp_int, f32

log = logging.getLogger(__name__)

STATUSTEXT_LEN = 50
BOOT_GRACE_S = 10.0  # after the kernels are ready, BOOT (not CRITICAL) while no sample has come yet
AUTOPILOT_TIMEOUT_S = 5.0
U32 = 0xFFFFFFFF
MAVLINK_XML_VERSION = 3  # HEARTBEAT.mavlink_version: common.xml's <version>


def heartbeat(dialect, system_status: int, as_autopilot: bool):
    """HEARTBEAT: a generic autopilot (standalone / monitoring system) or an onboard component."""
    d = dialect
    if as_autopilot:
        return d.MAVLink_heartbeat_message(d.MAV_TYPE_GENERIC, d.MAV_AUTOPILOT_GENERIC,
                                           d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, system_status, MAVLINK_XML_VERSION)
    return d.MAVLink_heartbeat_message(d.MAV_TYPE_ONBOARD_CONTROLLER, d.MAV_AUTOPILOT_INVALID, 0, 0,
                                       system_status, MAVLINK_XML_VERSION)


def statustexts(dialect, severity: int, text: str, text_id: int) -> list:
    """One STATUSTEXT, or several chunks sharing ``text_id`` (1..65535) when the text exceeds 50 bytes."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= STATUSTEXT_LEN:
        return [dialect.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")  # the last chunk must carry the terminating NUL
    return [dialect.MAVLink_statustext_message(severity, c, text_id & 0xFFFF or 1, i) for i, c in enumerate(chunks)]


def _finite_or_zero(x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return 0.0
    return v if math.isfinite(v) else 0.0


def acf_status(dialect, time_boot_ms: int, diagnostics: dict, samples_received: int, samples_missing: int,
               gap_events: int, rejected_unsigned: int):
    """ACF_STATUS (acf.xml) from ``Estimator.diagnostics()`` and the daemon's counters, every field within
    its wire type whatever the sensor sent (an accelerometer norm beyond float32's range included)."""
    d = dialect
    initialised = bool(diagnostics.get("initialised", True))
    disturbed = bool(diagnostics.get("observer_disturbed", False))
    state = (d.ACF_OBSERVER_STATE_UNINITIALISED if not initialised else
             d.ACF_OBSERVER_STATE_DISTURBED if disturbed else d.ACF_OBSERVER_STATE_NOMINAL)
    ext = diagnostics.get("external_acceleration", 0.0)
    try:
        ext = f32(float(ext if ext is not None else 0.0))
    except (TypeError, ValueError):
        ext = math.nan
    bias = list(diagnostics.get("gyro_bias_rad_s", (0.0, 0.0, 0.0)) or ())[:3]
    bias = [f32(_finite_or_zero(b)) for b in bias] + [0.0] * (3 - len(bias))
    branch = clamp_int(_finite_or_zero(diagnostics.get("gimbal_branch", 0) or 0), -128, 127)
    try:
        bias_sd = f32(float(diagnostics.get("gyro_bias_sd_rad_s", math.nan)))
    except (TypeError, ValueError):
        bias_sd = math.nan
    return d.MAVLink_acf_status_message(
        time_boot_ms & U32, state, 1 if disturbed else 0, ext, branch, bias, clamp_int(samples_received, 0, U32),
        clamp_int(samples_missing, 0, U32), clamp_int(gap_events, 0, 0xFFFF), clamp_int(rejected_unsigned, 0, U32),
        at_rest=1 if diagnostics.get("at_rest", False) else 0,
        mag_disturbed=1 if diagnostics.get("mag_disturbed", False) else 0, gyro_bias_sd=bias_sd,
    )


class Health:
    """HEARTBEAT ``system_status`` from the kernels, the port and the samples."""

    def __init__(self, dialect, stale_after_s: float):
        self.dialect = dialect
        self.stale_after_s = stale_after_s
        self.kernels_ready_s: float | None = None  # None: still compiling

    def state(self, now_s: float, port_open: bool, ever_connected: bool, last_sample_s: float | None,
              initialised: bool) -> int:
        d = self.dialect
        if self.kernels_ready_s is None:
            return d.MAV_STATE_BOOT
        flowing = last_sample_s is not None and now_s - last_sample_s < self.stale_after_s
        if not port_open or not flowing:
            # never had a sample and still trying: booting; had one, or the port failed: critical
            if last_sample_s is None and not (ever_connected and not port_open):
                return d.MAV_STATE_BOOT if now_s - self.kernels_ready_s < BOOT_GRACE_S else d.MAV_STATE_CRITICAL
            return d.MAV_STATE_CRITICAL
        return d.MAV_STATE_ACTIVE if initialised else d.MAV_STATE_STANDBY


class AutopilotWatch:
    """Whether an autopilot shares the bridge's system id, from its heartbeats."""

    def __init__(self, dialect, system_id: int, own_component: int):
        self.dialect = dialect
        self.system_id = system_id
        self.own_component = own_component
        self.component: int | None = None
        self.autopilot_type: int | None = None
        self.last_seen_s: float | None = None

    def on_heartbeat(self, msg, now_s: float) -> bool:
        """Note ``msg`` (a HEARTBEAT); True when it is the first of an autopilot (not seen for 5 s)."""
        d = self.dialect
        if msg.get_srcSystem() != self.system_id or msg.get_srcComponent() == self.own_component:
            return False
        if msg.autopilot == d.MAV_AUTOPILOT_INVALID or msg.type in (d.MAV_TYPE_GCS, d.MAV_TYPE_ONBOARD_CONTROLLER):
            return False
        new = not self.present(now_s)
        self.component = msg.get_srcComponent()
        self.autopilot_type = msg.autopilot
        self.last_seen_s = now_s
        if new:
            log.info("autopilot on the link: system %d component %d (MAV_AUTOPILOT %d)", self.system_id,
                     self.component, msg.autopilot)
        return new

    def present(self, now_s: float) -> bool:
        return self.last_seen_s is not None and now_s - self.last_seen_s < AUTOPILOT_TIMEOUT_S
