"""The command microservice (MAVLink guide, "Command Protocol"): COMMAND_LONG and COMMAND_INT alike.

Both carry a command id and seven parameters (COMMAND_INT's x/y as integers, a frame for positions that no
command here uses); each is answered with one COMMAND_ACK to its sender:

- MAV_CMD_ACF_RESET_ESTIMATOR (acf.xml): the estimator re-initialises from the next samples;
- MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION, and the older MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
  AUTOPILOT_VERSION with the capabilities PARAM_FLOAT | MAVLINK2 (ground stations ask every component, and
  read from it that the parameters are plain floats);
- MAV_CMD_SET_MESSAGE_INTERVAL / MAV_CMD_GET_MESSAGE_INTERVAL for the messages whose rate can be read
  (``intervals``: HEARTBEAT, ACF_STATUS, ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY) and set (``set_interval``:
  the telemetry streams); GET answers MESSAGE_INTERVAL (interval in µs, −1 stopped, 0 not sent here);
- anything else: MAV_RESULT_UNSUPPORTED.
"""
from __future__ import annotations

import logging
from typing import Any, Callable

log = logging.getLogger(__name__)


class CommandServer:
    def __init__(self, dialect, system_id: int, component_id: int, *, reset: Callable[[], None],
                 interval_us: Callable[[int], int | None], set_interval: Callable[[int, float], int],
                 notify: Callable[[int, str], None]):
        self.dialect = dialect
        self.system_id = system_id
        self.component_id = component_id
        self.reset = reset
        self.interval_us = interval_us
        self.set_interval = set_interval
        self.notify = notify

    def _for_me(self, msg, ids: tuple[int, int] | None) -> bool:
        system_id, component_id = ids or (self.system_id, self.component_id)
        return msg.target_system in (0, system_id) and msg.target_component in (0, component_id)

    def handle(self, msg, reply: Callable[[Any], None], ids: tuple[int, int] | None = None) -> None:
        """COMMAND_LONG or COMMAND_INT (the caller routes by type), addressed to the bridge or to ``ids``."""
        if not self._for_me(msg, ids):
            return
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        result = self._run(msg, int(msg.command), params, reply)
        reply(self.dialect.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                       msg.get_srcComponent()))

    def _run(self, msg, command: int, p: tuple, reply) -> int:
        d = self.dialect
        if (command == d.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == d.MAVLINK_MSG_ID_AUTOPILOT_VERSION) or (
                command == d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            reply(self._autopilot_version())
            return d.MAV_RESULT_ACCEPTED
        if command == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_interval(int(p[0]), float(p[1]))
            if result == d.MAV_RESULT_ACCEPTED:
                log.info("message %d interval set to %g µs by %d/%d", int(p[0]), p[1], msg.get_srcSystem(),
                         msg.get_srcComponent())
            return result
        if command == d.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            interval = self.interval_us(msg_id)
            reply(d.MAVLink_message_interval_message(msg_id, 0 if interval is None else interval))
            return d.MAV_RESULT_ACCEPTED
        if command == d.MAV_CMD_ACF_RESET_ESTIMATOR:
            try:
                self.reset()
            except Exception as exc:  # a failing reset must not end the daemon
                log.error("estimator reset failed: %s", exc)
                return d.MAV_RESULT_FAILED
            log.info("estimator reset by %s from %d/%d", msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent())
            self.notify(d.MAV_SEVERITY_NOTICE, "estimator reset")
            return d.MAV_RESULT_ACCEPTED
        return d.MAV_RESULT_UNSUPPORTED

    def _autopilot_version(self):
        d = self.dialect
        try:
            from importlib.metadata import version

            major, minor, patch = (int(x) for x in (version("acf-bridge").split(".") + ["0", "0"])[:3])
        except Exception:
            major = minor = patch = 0
        release = d.FIRMWARE_VERSION_TYPE_OFFICIAL  # the low byte of flight_sw_version (MAVLink guide)
        sw = (major << 24) | (minor << 16) | (patch << 8) | release
        return d.MAVLink_autopilot_version_message(
            d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | d.MAV_PROTOCOL_CAPABILITY_MAVLINK2, sw, 0, 0, 0,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
