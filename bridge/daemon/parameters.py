"""The parameter microservice (MAVLink guide, "Parameter Protocol") over the estimator's parameters.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET are answered with PARAM_VALUE, as QGroundControl and
MAVSDK expect from any component:

- ids: ``ACF_`` and the field name with its unit dropped and its words abbreviated (``param_ids``; the unit
  is in the docs table, docs/parameters.md, made by ``python -m bridge.daemon.parameters``): ACF_KP,
  ACF_KI, ACF_HP_CORNER, ACF_ACC_NORM_THR… within the protocol's 16 characters;
- every value travels as MAV_PARAM_TYPE_REAL32: booleans as 0/1, integers as their float value. One type
  avoids the bytewise-versus-C-cast ambiguity for integer parameters between ground stations;
- an accepted PARAM_SET is applied to the running estimator, persisted (atomically, fsynced) in the state
  file and announced with PARAM_VALUE on every link;
- a rejected one (unknown id, a value out of range or not finite) is answered with PARAM_ERROR (345:
  MAV_PARAM_ERROR_DOES_NOT_EXIST / _VALUE_OUT_OF_RANGE), then, for a known id, PARAM_VALUE with the value
  kept (ground stations that predate PARAM_ERROR read the refusal from it), and the reason goes out as
  STATUSTEXT.
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any, Callable

from .durable import write_durably

log = logging.getLogger(__name__)

PARAM_ID_LEN = 16
PREFIX = "ACF_"
STATE_FORMAT = 1

# unit suffixes of the field names (the unit is in the docs table, not in the 16 characters)
_UNITS = ("_rad_s2", "_rad_s", "_1_s2", "_1_s", "_m_s2", "_rad", "_deg", "_hz", "_g2", "_g", "_s")
# words as ground-station users read them (ArduPilot/PX4 habits: NSE, THR, HDG)
_WORDS = {
    "highpass": "HP", "lowpass": "LP", "threshold": "THR", "observer": "OBS", "heading": "HDG", "error": "ERR",
    "noise": "NSE", "gyro": "GYR", "accel": "ACC", "angular": "ANG", "attitude": "ATT", "inclination": "INCL",
    "std": "SD", "kinematics": "KIN", "switch": "SW", "gravity": "GRAVITY",
}
# whole names that the word rule would make longer than 16 characters, or less clear
_NAMES = {"lowpass_corner_mag_rad_s": "MAG_CORNER", "cos_pitch_min": "COSPITCH_MIN",
          "switch_pitch_rad": "SWITCH_PITCH", "angular_accel_noise_rad_s2": "ANG_ACC_NSE"}


def _strip_unit(name: str) -> str:
    for unit in _UNITS:
        if name.endswith(unit) and len(name) > len(unit):
            return name[: -len(unit)]
    return name


def _shorten(words: list[str], room: int) -> str:
    """``words`` joined within ``room`` characters: the longest word loses its last letter until it fits."""
    words = list(words)
    while len("_".join(words)) > room and max(len(w) for w in words) > 1:
        i = max(range(len(words)), key=lambda k: (len(words[k]), -k))
        words[i] = words[i][:-1]
    return "_".join(words)[:room]


def param_id(name: str) -> str:
    """The MAVLink id of an estimator field: ``ACF_`` + the name without its unit, words abbreviated."""
    room = PARAM_ID_LEN - len(PREFIX)
    if name in _NAMES:
        return PREFIX + _NAMES[name]
    words = [_WORDS.get(w, w.upper()) for w in _strip_unit(name).split("_") if w]
    return PREFIX + _shorten(words or [name.upper()], room)


def param_ids(names: list[str]) -> dict[str, str]:
    """Field name -> MAVLink param id (≤ 16 chars, unique, deterministic in the order given)."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for name in names:
        pid = param_id(name)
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
        text = json.dumps({"format": STATE_FORMAT, "params": all_params}, indent=1, sort_keys=True)
        write_durably(self.path, text, ".params-")


class ParamServer:
    """Answers the parameter protocol for one estimator, persisting accepted values."""

    def __init__(self, dialect, estimator, estimator_name: str, state: StateFile, system_id: int,
                 component_id: int, notify: Callable[[int, str], None] | None = None):
        self.dialect = dialect
        self.estimator = estimator
        self.estimator_name = estimator_name
        self.state = state
        self.system_id = system_id
        self.component_id = component_id
        self.notify = notify or (lambda severity, text: None)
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

    def param_value_msg(self, name: str):
        index = self.names.index(name)
        return self.dialect.MAVLink_param_value_message(
            self.ids[name].encode("ascii"), self.value(name), self.dialect.MAV_PARAM_TYPE_REAL32,
            len(self.names), index
        )

    def _for_me(self, msg, ids: tuple[int, int] | None = None) -> bool:
        system_id, component_id = ids or (self.system_id, self.component_id)
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, system_id) and tc in (0, component_id)

    @staticmethod
    def _decode_id(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "ignore")
        return raw.split("\0", 1)[0]

    # --- the protocol -------------------------------------------------------------------------------------
    def handle(self, msg, reply: Callable[[Any], None], broadcast: Callable[[Any], None],
               ids: tuple[int, int] | None = None) -> None:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (the caller routes by type), addressed to the
        bridge or to ``ids`` (the monitoring system, which ground stations treat as a vehicle of its own)."""
        if not self._for_me(msg, ids):
            return
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self.names:
                reply(self.param_value_msg(name))
        elif kind == "PARAM_REQUEST_READ":
            name = None
            if msg.param_index >= 0:
                if msg.param_index < len(self.names):
                    name = self.names[msg.param_index]
            else:
                name = self.by_id.get(self._decode_id(msg.param_id))
            if name is not None:
                reply(self.param_value_msg(name))
            else:
                reply(self._error(msg, msg.param_id, msg.param_index, self.dialect.MAV_PARAM_ERROR_DOES_NOT_EXIST))
        elif kind == "PARAM_SET":
            self._set(msg, reply, broadcast)

    def _error(self, msg, param_id, param_index: int, error: int):
        raw = param_id if isinstance(param_id, bytes) else str(param_id).encode("ascii", "replace")
        return self.dialect.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                        raw[:PARAM_ID_LEN], param_index, error)

    def _set(self, msg, reply, broadcast) -> None:
        d = self.dialect
        pid = self._decode_id(msg.param_id)
        name = self.by_id.get(pid)
        if name is None:
            log.warning("PARAM_SET for unknown parameter %r refused", pid)
            reply(self._error(msg, pid, -1, d.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            self.notify(d.MAV_SEVERITY_WARNING, f"unknown parameter {pid}")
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
            reply(self._error(msg, pid, self.names.index(name), d.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE))
            reply(self.param_value_msg(name))
            self.notify(d.MAV_SEVERITY_WARNING, f"{pid} rejected: {exc}")
            return
        log.info("parameter %s (%s) set to %r (was %r)", pid, name, self.current(name), old)
        try:
            self._persist()
        except OSError as exc:
            log.error("cannot persist parameters to %s: %s — make its directory writable (StateDirectory=)",
                      self.state.path, exc)
            self.notify(d.MAV_SEVERITY_ERROR, f"param not saved: {exc.strerror or exc}")
        broadcast(self.param_value_msg(name))


def markdown_table(estimator_names) -> str:
    """docs/parameters.md: every estimator's fields, their MAVLink ids, units and docs."""
    import estimators

    lines = ["# MAVLink parameters", "",
             "Made by `python -m bridge.daemon.parameters > docs/parameters.md` from the estimators' own "
             "parameter lists (`bridge/daemon/parameters.py`: `ACF_` + the field name without its unit, words "
             "abbreviated). Every value travels as MAV_PARAM_TYPE_REAL32; the unit is the field name's.", ""]
    for est_name in estimator_names:
        est = estimators.make(est_name)
        items = [it for it in est.param_items() if _scalar(it[1]) is not None]
        ids = param_ids([it[0] for it in items])
        lines += [f"## `{est_name}`", "", "| MAVLink id | field (unit in the name) | default | description |",
                  "|---|---|---|---|"]
        for it in items:
            doc = str(getattr(it, "doc", "") or "").replace("|", "\\|")
            lines.append(f"| `{ids[it[0]]}` | `{it[0]}` | {getattr(it, 'default', it[1])!r} | {doc} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - the docs generator
    import estimators

    print(markdown_table(estimators.NAMES), end="")
