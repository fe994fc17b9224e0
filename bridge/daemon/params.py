"""The MAVLink parameter microservice over the estimator's parameters, and the reset command.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET are answered with PARAM_VALUE (MAVLink guide,
"Parameter protocol"), as QGroundControl expects from any component:

- ids are the estimator's field names upper-cased, shortened word by word to the protocol's 16 characters
  (``_shorten``; a clash gets a two-digit suffix); the map is logged at start;
- every value travels as MAV_PARAM_TYPE_REAL32: booleans as 0/1, integers as their float value. One type
  avoids the bytewise-versus-C-cast ambiguity for integer parameters between ground stations;
- an accepted PARAM_SET is applied to the running estimator, persisted (atomically, fsynced) in the state
  file and announced on every link; a rejected one is answered with the old value, and the reason goes out
  as STATUSTEXT.

COMMAND_LONG with ``MAV_CMD_ACF_RESET_ESTIMATOR`` (43100, acf.xml) resets the estimator; a request for
AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE 148, or the older REQUEST_AUTOPILOT_CAPABILITIES) is answered with
the capabilities PARAM_FLOAT | MAVLINK2; MAV_CMD_SET_MESSAGE_INTERVAL for ATTITUDE / ATTITUDE_QUATERNION sets
the output rate (both messages share it); every command is acknowledged with COMMAND_ACK (unknown ones with
MAV_RESULT_UNSUPPORTED).
"""
from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_LEN = 16
MAV_CMD_ACF_RESET_ESTIMATOR = 43100
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_ID_AUTOPILOT_VERSION = 148
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
STATE_FORMAT = 1


def _shorten(name: str) -> str:
    """``name`` upper-cased within 16 characters: the longest word loses its last letter until it fits,
    so every word (and the unit at the end) keeps its start: lowpass_corner_rad_s -> LOWP_CORNE_RAD_S."""
    words = name.upper().split("_")
    while len("_".join(words)) > PARAM_ID_LEN and max(len(w) for w in words) > 1:
        i = max(range(len(words)), key=lambda k: (len(words[k]), -k))
        words[i] = words[i][:-1]
    return "_".join(words)[:PARAM_ID_LEN]


def param_ids(names: list[str]) -> dict[str, str]:
    """Field name -> MAVLink param id (≤ 16 chars, unique, deterministic in the order given)."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for name in names:
        pid = _shorten(name)
        if pid in used:
            n = 1
            while True:
                cand = pid[: PARAM_ID_LEN - 2] + f"{n:02d}"
                if cand not in used:
                    pid = cand
                    break
                n += 1
        used.add(pid)
        out[name] = pid
    return out


def _scalar(value: Any) -> float | None:
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, (int, float)):
        return float(value)
    try:  # numpy scalars
        import numpy as np

        if isinstance(value, np.generic) and np.ndim(value) == 0:
            return float(value)
    except Exception:
        pass
    return None


def _items(estimator) -> list[tuple[str, Any]]:
    items = estimator.param_items()
    if isinstance(items, dict):
        return list(items.items())
    return [(it[0], it[1]) for it in items]


class StateFile:
    """Accepted parameter values per estimator, as JSON, replaced atomically and fsynced."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def read(self) -> dict[str, dict[str, Any]]:
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as exc:
            log.warning("parameter state file %s unreadable (%s): starting from the configured values", self.path, exc)
            return {}
        params = data.get("params", {}) if isinstance(data, dict) else {}
        return {k: v for k, v in params.items() if isinstance(v, dict)}

    def write(self, all_params: dict[str, dict[str, Any]]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"format": STATE_FORMAT, "params": all_params}, indent=1, sort_keys=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".params-", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        try:  # the rename itself survives power loss only once the directory is synced
            dfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass


class ParamServer:
    """Answers the parameter protocol for one estimator, persisting accepted values."""

    def __init__(self, estimator, estimator_name: str, state: StateFile, system_id: int, component_id: int,
                 notify: Callable[[int, str], None] | None = None,
                 set_interval: Callable[[int, float], int] | None = None):
        self.estimator = estimator
        self.estimator_name = estimator_name
        self.state = state
        self.system_id = system_id
        self.component_id = component_id
        self.notify = notify or (lambda severity, text: None)
        # MAV_CMD_SET_MESSAGE_INTERVAL handler: (message id, interval µs) -> MAV_RESULT
        self.set_interval = set_interval
        self.names: list[str] = []
        skipped = []
        for name, value in _items(estimator):
            if _scalar(value) is None:
                skipped.append(name)
            else:
                self.names.append(name)
        if skipped:
            log.info("estimator parameters not exposed over MAVLink (not scalars): %s", ", ".join(skipped))
        self.ids = param_ids(self.names)
        self.by_id = {pid: name for name, pid in self.ids.items()}
        log.info("MAVLink parameters: %s", ", ".join(f"{pid}={name}" for name, pid in self.ids.items()))

    # --- persistence ------------------------------------------------------------------------------------
    def restore(self) -> None:
        """Apply the values persisted for this estimator over the configured ones."""
        saved = self.state.read().get(self.estimator_name, {})
        for name, value in saved.items():
            if name not in self.ids:
                log.warning("state file %s: %s is no longer a parameter of %s; ignored", self.state.path, name,
                            self.estimator_name)
                continue
            try:
                self.estimator.set_param(name, value)
                log.info("parameter %s = %r restored from %s", name, value, self.state.path)
            except (ValueError, TypeError) as exc:
                log.warning("state file %s: %s = %r rejected (%s); keeping %r", self.state.path, name, value, exc,
                            self.value(name))

    def _persist(self) -> None:
        everything = self.state.read()
        everything[self.estimator_name] = {n: self.current(n) for n in self.names}
        self.state.write(everything)

    # --- values -------------------------------------------------------------------------------------------
    def current(self, name: str) -> Any:
        for n, v in _items(self.estimator):
            if n == name:
                return v.item() if hasattr(v, "item") else v
        raise KeyError(name)

    def value(self, name: str) -> float:
        return _scalar(self.current(name))  # type: ignore[return-value]

    def param_value_msg(self, dialect, name: str):
        index = self.names.index(name)
        return dialect.MAVLink_param_value_message(
            self.ids[name].encode("ascii"), self.value(name), MAV_PARAM_TYPE_REAL32, len(self.names), index
        )

    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    @staticmethod
    def _decode_id(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "ignore")
        return raw.split("\0", 1)[0]

    # --- the protocol -------------------------------------------------------------------------------------
    def handle(self, msg, dialect, reply: Callable[[Any], None], broadcast: Callable[[Any], None]) -> bool:
        """Handle ``msg`` if it belongs to the parameter or command protocol; True when it did."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for name in self.names:
                    reply(self.param_value_msg(dialect, name))
            return True
        if kind == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                name = None
                if msg.param_index >= 0:
                    if msg.param_index < len(self.names):
                        name = self.names[msg.param_index]
                else:
                    name = self.by_id.get(self._decode_id(msg.param_id))
                if name is not None:
                    reply(self.param_value_msg(dialect, name))
            return True
        if kind == "PARAM_SET":
            if self._for_me(msg):
                self._set(msg, dialect, reply, broadcast)
            return True
        if kind == "COMMAND_LONG":
            if self._for_me(msg):
                self._command(msg, dialect, reply)
            return True
        return False

    def _set(self, msg, dialect, reply, broadcast) -> None:
        pid = self._decode_id(msg.param_id)
        name = self.by_id.get(pid)
        if name is None:
            log.warning("PARAM_SET for unknown parameter %r ignored", pid)
            self.notify(4, f"unknown parameter {pid}")
            return
        old = self.current(name)
        value: Any = float(msg.param_value)
        if isinstance(old, bool):
            value = bool(value) if value in (0.0, 1.0) else value
        elif isinstance(old, int) and math.isfinite(value) and value == int(value):
            value = int(value)
        try:
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be a finite number")
            self.estimator.set_param(name, value)
        except (ValueError, TypeError) as exc:
            log.warning("PARAM_SET %s = %r rejected: %s; keeping %r", pid, msg.param_value, exc, old)
            self.notify(4, f"{pid} rejected: {exc}")
            reply(self.param_value_msg(dialect, name))
            return
        log.info("parameter %s (%s) set to %r (was %r)", pid, name, self.current(name), old)
        try:
            self._persist()
        except OSError as exc:
            log.error("cannot persist parameters to %s: %s — make its directory writable (StateDirectory=)",
                      self.state.path, exc)
            self.notify(3, f"param not saved: {exc.strerror or exc}")
        broadcast(self.param_value_msg(dialect, name))

    def _autopilot_version(self, dialect):
        try:
            from importlib.metadata import version

            major, minor, patch = (int(x) for x in (version("acf-bridge").split(".") + ["0", "0"])[:3])
        except Exception:
            major = minor = patch = 0
        sw = (major << 24) | (minor << 16) | (patch << 8) | 0xFF  # 0xFF: an official release (MAVLink guide)
        return dialect.MAVLink_autopilot_version_message(
            # what ground stations read from it: parameters are plain floats, MAVLink 2 is spoken
            dialect.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | dialect.MAV_PROTOCOL_CAPABILITY_MAVLINK2, sw, 0, 0, 0,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    def _command(self, msg, dialect, reply) -> None:
        result = MAV_RESULT_UNSUPPORTED
        asks_version = (msg.command == MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == MSG_ID_AUTOPILOT_VERSION) or (
            msg.command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
        if asks_version:
            # ground stations ask every component: tells them the parameters are floats (no bytewise encoding)
            reply(self._autopilot_version(dialect))
            result = MAV_RESULT_ACCEPTED
        elif msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and self.set_interval is not None:
            result = self.set_interval(int(msg.param1), float(msg.param2))
        elif msg.command == MAV_CMD_ACF_RESET_ESTIMATOR:
            try:
                self.estimator.reset()
                result = MAV_RESULT_ACCEPTED
                log.info("estimator reset by COMMAND_LONG from %d/%d", msg.get_srcSystem(), msg.get_srcComponent())
                self.notify(5, "estimator reset")
            except Exception as exc:  # a failing reset must not end the daemon
                log.error("estimator reset failed: %s", exc)
                result = MAV_RESULT_FAILED
        reply(dialect.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
