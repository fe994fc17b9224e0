"""The telemetry microservice: the estimate out as ATTITUDE (30), ATTITUDE_QUATERNION (31) and ODOMETRY (331).

Every message of a sample carries that sample's stamp (``clock.SampleClock``: its device time mapped onto
the boot clock): ``time_boot_ms`` in ATTITUDE / ATTITUDE_QUATERNION, ``time_usec`` in ODOMETRY (the same
stamp on the bridge's MAVLink clock, ``timesync``: the autopilot's clock once synchronised, else the boot
clock).

Two streams, each decimated to its own rate by the sample stamps:

- **monitoring**: ATTITUDE + ATTITUDE_QUATERNION (NED from FRD body, ZYX Euler angles in −π..π, the
  bias-corrected body rates), for ground stations. Ground stations (QGroundControl, MAVROS, MAVSDK's
  Telemetry) take ATTITUDE* from any component of a system, so while an autopilot is on the bridge's system id
  the monitoring stream goes out under ``monitor_system_id`` (component 1, with its own HEARTBEAT from
  ``status``) and is shown as a vehicle of its own; ``monitor_system_id == system_id`` keeps it on the
  vehicle's id (mixing two estimates on one vehicle: only when asked). With no autopilot, and in
  ``standalone`` mode, it goes out as the bridge.
- **odometry**: ODOMETRY for the autopilot (PX4 ``MavlinkReceiver::handle_message_odometry`` → EKF2's
  external vision; ArduPilot ``GCS_MAVLINK::handle_odometry`` → ``AP_VisualOdom``), on by default whenever an
  autopilot is on the link (``odometry = "auto"``), always (``"on"``) or never (``"off"``):
  ``q`` the attitude of the FRD body relative to the local frame, ``frame_id`` MAV_FRAME_LOCAL_FRD (heading
  relative to an arbitrary origin, the only frame ArduPilot accepts) or MAV_FRAME_LOCAL_NED when configured
  (``odometry_frame = "ned"``: heading referenced to magnetic north, for PX4), ``child_frame_id``
  MAV_FRAME_BODY_FRD, position and velocity NaN (unknown), angular rates the bias-corrected gyro,
  ``pose_covariance`` the estimator's roll/pitch/yaw variances (diagnostic ``attitude_var_rad2``) on the
  diagonal at 15, 18, 20 with the unknown position variances as ``POSITION_VAR_UNKNOWN_M2`` (a first
  element that is a number: ArduPilot reads the angle error only then), or NaN in the first element
  when the estimator gives no variances; an axis the estimator marks NaN goes out as π² (no information);
  ``velocity_covariance`` NaN first (unknown); ``reset_counter`` the estimator's ``reset_counter`` plus the
  daemon's own resets (reset command) plus the changes of ``time_usec``'s time base (``timesync``:
  ``time_base_epoch``, boot clock ↔ the autopilot's, where ``time_usec`` jumps); ``estimator_type`` MAV_ESTIMATOR_TYPE_VISION (the type PX4 routes to
  EKF2's external-vision fusion: it drops NAIVE and the others; ArduPilot ignores it); ``quality`` −1 before
  the estimator is aligned, 100 nominal, 50 while the observer flags external acceleration or a disturbed
  field, 1 while no magnetometer data arrive (heading from the gyro alone).

Wire format: ``wire.FramePacker`` packs these three from tuples (byte-identical to pymavlink; the monitoring pair
by ``wire.PairPacker``, one compiled call for both), every float
through ``wire.f32``-safe values: a non-finite estimate is not sent at all (counted), finite ones are within
float32's range by construction (unit quaternion, angles in −π..π) except the rates, which are clamped.
"""
from __future__ import annotations

import math
from typing import Callable

from .wire import FramePacker, PairPacker, f32

NAN = math.nan
POSITION_VAR_UNKNOWN_M2 = 1e12  # σ = 1000 km: a number, but no information
VAR_UNKNOWN_RAD2 = math.pi ** 2
_NAN21 = (NAN,) + (0.0,) * 20
ODOMETRY_MODES = ("auto", "on", "off")
ODOMETRY_FRAMES = ("frd", "ned")
QUALITY_FAILED, QUALITY_WORST, QUALITY_DISTURBED, QUALITY_BEST = -1, 1, 50, 100

ATTITUDE_ORDER = ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
ATTITUDE_Q_ORDER = ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed", "repr_offset_q")
ODOMETRY_ORDER = ("time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed",
                   "pose_covariance", "velocity_covariance", "frame_id", "child_frame_id", "reset_counter",
                   "estimator_type", "quality")


def monitoring_pair(dialect) -> PairPacker:
    """The packer of the monitoring pair, ATTITUDE_QUATERNION then ATTITUDE, in this module's field orders."""
    return PairPacker(FramePacker(dialect, "ATTITUDE_QUATERNION", ATTITUDE_Q_ORDER),
                      FramePacker(dialect, "ATTITUDE", ATTITUDE_ORDER))


def pose_covariance(attitude_var_rad2) -> tuple:
    """ODOMETRY ``pose_covariance`` (upper triangle of x, y, z, roll, pitch, yaw, row-major) from the
    estimator's roll/pitch/yaw variances; NaN first element when it gives none."""
    if attitude_var_rad2 is None:
        return _NAN21
    try:
        var = [float(v) for v in attitude_var_rad2][:3]
    except (TypeError, ValueError):
        return _NAN21
    if len(var) != 3:
        return _NAN21
    var = [f32(v) if v == v and v >= 0.0 else VAR_UNKNOWN_RAD2 for v in var]
    cov = [0.0] * 21
    cov[0] = cov[6] = cov[11] = POSITION_VAR_UNKNOWN_M2  # the diagonal of rows x, y, z
    cov[15], cov[18], cov[20] = var  # the diagonal of rows roll, pitch, yaw
    return tuple(cov)


def odometry_quality(diagnostics: dict, mag_seen: bool) -> int:
    if not diagnostics.get("initialised", True):
        return QUALITY_FAILED
    if not mag_seen:
        return QUALITY_WORST
    if diagnostics.get("observer_disturbed", False) or diagnostics.get("mag_disturbed", False):
        return QUALITY_DISTURBED
    return QUALITY_BEST


class Decimator:
    """Out when a whole output interval of sample time has passed (phase accumulator; the first goes out)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self.phase = 1.0

    def due(self, dt_s: float) -> bool:
        self.phase += self.rate_hz * dt_s
        if self.phase < 1.0 - 1e-6:
            return False
        self.phase = self.phase - 1.0 if self.phase < 2.0 else 0.0
        return True

    def samples_to_due(self, dt_s: float) -> int:
        """How many more samples ``dt_s`` apart until the next one out (1: the very next; also when unknown)."""
        step = self.rate_hz * dt_s
        if not step > 0.0:
            return 1
        return max(1, math.ceil((1.0 - 1e-6 - self.phase) / step))


class Telemetry:
    """Sends each estimate on the links: the monitoring pair and ODOMETRY, at their rates."""

    def __init__(self, dialect, links, *, system_id: int, component_id: int, monitor_system_id: int,
                 standalone: bool, attitude_rate_hz: float, odometry_rate_hz: float, odometry: str = "auto",
                 odometry_frame: str = "frd", max_rate_hz: float = math.inf,
                 mavlink_us: Callable[[float], int] = lambda stamp_s: int(stamp_s * 1e6),
                 time_base_epoch: Callable[[], int] = lambda: 0):
        d = dialect
        self.dialect = d
        self.links = links
        self.system_id = system_id
        self.component_id = component_id
        self.monitor_system_id = monitor_system_id
        self.standalone = standalone
        self.max_rate_hz = max_rate_hz
        self.mavlink_us = mavlink_us  # boot-clock stamp (s) -> the MAVLink clock (µs): timesync
        self.time_base_epoch = time_base_epoch  # changes of that clock's base so far: timesync
        self.configured_attitude_rate_hz = attitude_rate_hz
        self.configured_odometry_rate_hz = odometry_rate_hz
        self.attitude = Decimator(attitude_rate_hz)
        self.odometry_stream = Decimator(odometry_rate_hz)
        self.odometry_mode = odometry
        self.frame_id = d.MAV_FRAME_LOCAL_NED if odometry_frame == "ned" else d.MAV_FRAME_LOCAL_FRD
        self.child_frame_id = d.MAV_FRAME_BODY_FRD
        self.estimator_type = d.MAV_ESTIMATOR_TYPE_VISION
        self._pair = monitoring_pair(d)
        self._odom = FramePacker(d, "ODOMETRY", ODOMETRY_ORDER)
        self.autopilot_present = False
        self.daemon_resets = 0
        self.sent = 0  # monitoring pairs
        self.odometry_sent = 0
        self.nonfinite = 0

    # --- routing ---
    @property
    def monitor_source(self) -> tuple[int, int] | None:
        """Who the monitoring pair goes out as; None: as the bridge (the links' own source)."""
        if self.autopilot_present and not self.standalone and self.monitor_system_id != self.system_id:
            return (self.monitor_system_id, self.dialect.MAV_COMP_ID_AUTOPILOT1)
        return None

    @property
    def odometry_on(self) -> bool:
        return self.odometry_mode == "on" or (self.odometry_mode == "auto" and self.autopilot_present)

    def samples_to_next_output(self, dt_s: float) -> int:
        """Samples ``dt_s`` apart until the next one that sends anything (1: the very next one)."""
        k = self.attitude.samples_to_due(dt_s)
        if self.odometry_on:
            k = min(k, self.odometry_stream.samples_to_due(dt_s))
        return k

    # --- message intervals (commands.py) ---
    def interval_us(self, msg_id: int) -> int | None:
        d = self.dialect
        if msg_id in (d.MAVLINK_MSG_ID_ATTITUDE, d.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            return int(round(1e6 / self.attitude.rate_hz))
        if msg_id == d.MAVLINK_MSG_ID_ODOMETRY:
            return int(round(1e6 / self.odometry_stream.rate_hz)) if self.odometry_on else -1
        return None

    def set_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ATTITUDE / ATTITUDE_QUATERNION share one rate, ODOMETRY has its own,
        both at most the sensor rate; 0 restores the configured rate, −1 stops ODOMETRY. A MAV_RESULT."""
        d = self.dialect
        if msg_id in (d.MAVLINK_MSG_ID_ATTITUDE, d.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            stream, configured = self.attitude, self.configured_attitude_rate_hz
        elif msg_id == d.MAVLINK_MSG_ID_ODOMETRY:
            stream, configured = self.odometry_stream, self.configured_odometry_rate_hz
            if interval_us == -1:
                self.odometry_mode = "off"
                return d.MAV_RESULT_ACCEPTED
            if self.odometry_mode == "off":
                self.odometry_mode = "on"
        else:
            return d.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:
            stream.rate_hz = configured
        elif interval_us > 0:
            stream.rate_hz = min(1e6 / interval_us, self.max_rate_hz)
        else:
            return d.MAV_RESULT_DENIED  # the monitoring stream is what the bridge is for
        return d.MAV_RESULT_ACCEPTED

    # --- the per-sample path ---
    def on_estimate(self, stamp_s: float, dt_s: float, att, diagnostics, mag_seen: bool) -> None:
        """One estimate with its sample's stamp (boot clock, s) and the interval it advanced the device clock.

        ``diagnostics`` is a callable returning the estimator's diagnostics dict (only called when ODOMETRY
        goes out)."""
        monitor, odom = self.due(dt_s)
        if monitor or odom:
            self.send(stamp_s, monitor, odom, att, diagnostics, mag_seen)

    def due(self, dt_s: float) -> tuple[bool, bool]:
        """Whether the sample ``dt_s`` after the previous one goes out: (the monitoring pair, ODOMETRY). Both
        decimators advance: the caller then stamps and ``send``s only what is due."""
        monitor = self.attitude.due(dt_s)
        odom = self.odometry_stream.due(dt_s) and self.odometry_on  # both clocks run: same samples at same rates
        return monitor, odom

    def send(self, stamp_s: float, monitor: bool, odom: bool, att, diagnostics, mag_seen: bool) -> None:
        """The messages ``due`` said, for one estimate with its sample's stamp (boot clock, s)."""
        self.send_values(stamp_s, monitor, odom, att.quat_wxyz.tolist(), att.euler_rpy_rad.tolist(),
                         att.rates_rad_s.tolist(), diagnostics, mag_seen)

    def send_values(self, stamp_s: float, monitor: bool, odom: bool, quat_wxyz, euler_rpy_rad, rates_rad_s,
                    diagnostics, mag_seen: bool) -> None:
        """``send`` for an estimate as plain floats (sequences of 4, 3 and 3)."""
        w, x, y, z = quat_wxyz
        wx, wy, wz = rates_rad_s
        if not math.isfinite(w + x + y + z + wx + wy + wz):
            self.nonfinite += 1
            return
        if w < 0.0:  # one hemisphere on the wire; q and −q are the same rotation
            w, x, y, z = -w, -x, -y, -z
        wx, wy, wz = f32(wx), f32(wy), f32(wz)
        out = []  # this sample's messages: one write per link (Links.send_frames)
        if monitor:
            r, p, yaw = euler_rpy_rad
            if math.isfinite(r + p + yaw):
                out.append((self._pair, (stamp_s, w, x, y, z, r, p, yaw, wx, wy, wz), self.monitor_source))
                self.sent += 1
            else:
                self.nonfinite += 1
        if odom:
            diag = diagnostics()
            reset = (int(diag.get("reset_counter", 0) or 0) + self.daemon_resets + self.time_base_epoch()) & 0xFF
            values = (self.mavlink_us(stamp_s), NAN, NAN, NAN, w, x, y, z, NAN, NAN, NAN, wx, wy, wz,
                      *pose_covariance(diag.get("attitude_var_rad2")), *_NAN21,
                      self.frame_id, self.child_frame_id, reset, self.estimator_type,
                      odometry_quality(diag, mag_seen))
            out.append((self._odom, values, None))
            self.odometry_sent += 1
        if out:
            self.links.send_frames(out)
