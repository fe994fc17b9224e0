"""The daemon's configuration: a TOML file, then command-line flags over it, validated at start.

Every wrong value stops the daemon with a ``ConfigError`` naming the key and the fix. The file's layout
(every key optional; the defaults shown)::

    [device]
    port = "/dev/ttyUSB0"        # the MTi's serial port
    baud = 115200                # its baud rate (the MTi factory default; 921600 for 400 Hz)
    rate_hz = 100.0              # the sensor rate the MTi is configured to output
    configure = true             # configure the MTi's outputs at start (false: use its stored configuration)
    mounting = "z-up"            # sensor -> FRD body: "z-up", "identity", "roll,pitch,yaw deg" or "w,x,y,z"

    [estimator]
    name = "acf"                 # one of estimators.NAMES
    [estimator.params]           # the estimator's Params fields, by name
    # kp_1_s = 0.5              (MAVLink: KP_1_S; `acf-bridge replay --list-params` lists them)

    [mavlink]
    outputs = ["udpout:127.0.0.1:14550"]   # pymavlink connection strings, several at once
    serial_baud = 57600          # baud for serial outputs given without ",BAUD"
    system_id = 1                # the vehicle's system id: a companion component shares it
    component_id = 200           # MAV_COMP_ID_IMU (1 in standalone mode: MAV_COMP_ID_AUTOPILOT1)
    rate_hz = 50.0               # ATTITUDE / ATTITUDE_QUATERNION rate, decimated from device.rate_hz (≤ it)
    status_rate_hz = 1.0         # ACF_STATUS rate
    standalone = false           # announce a generic autopilot (a ground station on a bench)
    monitor_system_id = 101      # ATTITUDE* go out under this id while an autopilot shares system_id
                                 # (= system_id: on the vehicle's id, mixing two estimates on one vehicle)
    odometry = "auto"            # ODOMETRY for the autopilot: "auto" (while one is on the link), "on", "off"
    odometry_rate_hz = 50.0      # ODOMETRY rate (≤ device.rate_hz)
    odometry_frame = "frd"       # "frd": heading from an arbitrary origin (ArduPilot needs it); "ned": north
    signing_key_file = ""        # 64 hex digits or 32 bytes: sign outgoing, require signed PARAM_SET/COMMAND_*
    allow_peers = []             # UDP: only these IP addresses are heard (empty: everyone who reaches the port)

    [state]
    file = ""                    # parameter state; default $STATE_DIRECTORY/params.json or ~/.local/state/acf-bridge/

    [record]
    dir = ""                     # write raw bytes and estimates here ("" = off)
    max_file_mb = 64.0           # rotate each file at this size
    max_files = 50               # keep at most this many files of each kind (oldest deleted)

Component id: the default is MAV_COMP_ID_IMU (200) rather than MAV_COMP_ID_ONBOARD_COMPUTER (191),
because the bridge *is* an attitude sensor and 191 is usually taken by other companion software
(MAVROS, mavlink-router clients, MAVSDK apps). In ``standalone`` mode the default is 1
(MAV_COMP_ID_AUTOPILOT1): ground stations and MAVSDK look for the autopilot there.
"""
from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MAV_COMP_ID_AUTOPILOT1 = 1
#: The one configuration path: the unit's ExecStart, the README and ``--config``'s default (read when it exists).
DEFAULT_PATH = "/etc/acf-bridge/config.toml"
MAV_COMP_ID_IMU = 200


class ConfigError(ValueError):
    """A configuration value the daemon cannot start with; the message names the key and the fix."""


@dataclass
class Config:
    device_port: str = "/dev/ttyUSB0"
    device_baud: int = 115200
    device_rate_hz: float = 100.0
    device_configure: bool = True
    mounting: str = "z-up"
    estimator: str = "acf"
    estimator_params: dict[str, Any] = field(default_factory=dict)
    outputs: list[str] = field(default_factory=lambda: ["udpout:127.0.0.1:14550"])
    serial_baud: int = 57600
    system_id: int = 1
    component_id: int | None = None  # None: the mode's default (see component_id_effective)
    rate_hz: float = 50.0
    status_rate_hz: float = 1.0
    standalone: bool = False
    monitor_system_id: int = 101
    odometry: str = "auto"
    odometry_rate_hz: float = 50.0
    odometry_frame: str = "frd"
    allow_peers: list[str] = field(default_factory=list)
    signing_key_file: str = ""
    state_file: str = ""
    record_dir: str = ""
    record_max_file_mb: float = 64.0
    record_max_files: int = 50
    source: str = "(defaults)"

    @property
    def component_id_effective(self) -> int:
        if self.component_id is not None:
            return self.component_id
        return MAV_COMP_ID_AUTOPILOT1 if self.standalone else MAV_COMP_ID_IMU

    @property
    def state_path(self) -> Path:
        if self.state_file:
            return Path(self.state_file)
        base = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
        if base:
            return Path(base) / "params.json"
        xdg = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
        return Path(xdg) / "acf-bridge" / "params.json"

    @property
    def signing_state_path(self) -> Path:
        """The signing timestamps (replay protection across restarts), beside the parameter state."""
        return self.state_path.with_name(self.state_path.stem + ".signing.json")


# TOML key -> (Config attribute, expected types)
_KEYS: dict[str, dict[str, tuple[str, tuple[type, ...]]]] = {
    "device": {"port": ("device_port", (str,)), "baud": ("device_baud", (int,)), "mounting": ("mounting", (str,)),
               "rate_hz": ("device_rate_hz", (int, float)), "configure": ("device_configure", (bool,))},
    "estimator": {"name": ("estimator", (str,)), "params": ("estimator_params", (dict,))},
    "mavlink": {
        "outputs": ("outputs", (list,)), "serial_baud": ("serial_baud", (int,)),
        "system_id": ("system_id", (int,)), "component_id": ("component_id", (int,)),
        "rate_hz": ("rate_hz", (int, float)), "status_rate_hz": ("status_rate_hz", (int, float)),
        "standalone": ("standalone", (bool,)), "signing_key_file": ("signing_key_file", (str,)),
        "monitor_system_id": ("monitor_system_id", (int,)), "odometry": ("odometry", (str,)),
        "odometry_rate_hz": ("odometry_rate_hz", (int, float)), "odometry_frame": ("odometry_frame", (str,)),
        "allow_peers": ("allow_peers", (list,)),
    },
    "state": {"file": ("state_file", (str,))},
    "record": {"dir": ("record_dir", (str,)), "max_file_mb": ("record_max_file_mb", (int, float)),
               "max_files": ("record_max_files", (int,))},
}
_TYPE_NAMES = {str: "a string", int: "an integer", float: "a number", bool: "true or false", list: "a list",
               dict: "a table"}


def _from_toml(cfg: Config, path: Path) -> None:
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist — pass an existing file to --config") from None
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror} — check its path and permissions") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:  # binary bytes: not a text file at all
        raise ConfigError(f"config file {path} is not a text file — give a TOML file (see 'acf-bridge run --help')"
                          ) from None
    for section, table in data.items():
        if section not in _KEYS:
            raise ConfigError(f"{path}: unknown section [{section}] — valid sections: {', '.join(_KEYS)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: '{section}' must be a table ([{section}])")
        for key, value in table.items():
            if key not in _KEYS[section]:
                raise ConfigError(
                    f"{path}: unknown key {section}.{key} — valid keys in [{section}]: {', '.join(_KEYS[section])}"
                )
            attr, types = _KEYS[section][key]
            ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
            if not ok:
                want = " or ".join(_TYPE_NAMES[t] for t in types)
                raise ConfigError(f"{path}: {section}.{key} = {value!r} must be {want}")
            setattr(cfg, attr, value)
    cfg.source = str(path)


def _apply_flags(cfg: Config, args) -> None:
    get = lambda name: getattr(args, name, None)  # noqa: E731
    if get("device"):
        cfg.device_port = args.device
    if get("baud") is not None:
        cfg.device_baud = args.baud
    if get("sensor_rate") is not None:
        cfg.device_rate_hz = args.sensor_rate
    if get("mounting"):
        cfg.mounting = args.mounting
    if get("estimator"):
        cfg.estimator = args.estimator
    for item in get("param") or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"--param {item!r}: write it as NAME=VALUE, e.g. --param kp_1_s=0.5 "
                              "('acf-bridge replay --list-params' lists them)")
        cfg.estimator_params[name.strip()] = _parse_scalar(value.strip())
    if get("mavlink"):
        cfg.outputs = list(args.mavlink)
    if get("rate") is not None:
        cfg.rate_hz = args.rate
    if get("status_rate") is not None:
        cfg.status_rate_hz = args.status_rate
    if get("standalone"):
        cfg.standalone = True
    if get("system_id") is not None:
        cfg.system_id = args.system_id
    if get("component_id") is not None:
        cfg.component_id = args.component_id
    if get("signing_key") is not None:
        cfg.signing_key_file = args.signing_key
    if get("monitor_system_id") is not None:
        cfg.monitor_system_id = args.monitor_system_id
    if get("odometry"):
        cfg.odometry = args.odometry
    if get("odometry_rate") is not None:
        cfg.odometry_rate_hz = args.odometry_rate
    if get("allow_peer"):
        cfg.allow_peers = list(args.allow_peer)
    if get("state_file"):
        cfg.state_file = args.state_file
    if get("record"):
        cfg.record_dir = args.record


def _parse_scalar(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def validate(cfg: Config) -> None:
    if not cfg.device_port:
        raise ConfigError("device.port is empty — set it to the MTi's serial port, e.g. /dev/ttyUSB0 (or --device)")
    if not 1200 <= cfg.device_baud <= 4_000_000:
        raise ConfigError(f"device.baud = {cfg.device_baud} is out of range — use the MTi's rate, e.g. 115200 or 921600")
    from estimators import NAMES
    from estimators.rotations import parse_mounting

    try:
        parse_mounting(cfg.mounting)
    except (ValueError, TypeError) as exc:
        raise ConfigError(
            f"device.mounting = {cfg.mounting!r}: {exc} — use 'z-up', 'identity', 'roll,pitch,yaw deg' or 'w,x,y,z'"
        ) from None
    if cfg.estimator not in NAMES:
        raise ConfigError(f"estimator.name = {cfg.estimator!r} is unknown — choose one of {', '.join(NAMES)}")
    if not cfg.outputs:
        raise ConfigError("mavlink.outputs is empty — give at least one, e.g. ['udpout:127.0.0.1:14550'] (or --mavlink)")
    for url in cfg.outputs:
        if not isinstance(url, str) or not url.strip():
            raise ConfigError(f"mavlink.outputs has {url!r} — each output is a pymavlink connection string")
        _check_url(url)
    for key, value in (("mavlink.system_id", cfg.system_id), ("mavlink.component_id", cfg.component_id_effective),
                       ("mavlink.monitor_system_id", cfg.monitor_system_id)):
        if not 1 <= value <= 255:
            raise ConfigError(f"{key} = {value} is out of range — MAVLink ids are 1..255")
    if not 1200 <= cfg.serial_baud <= 4_000_000:
        raise ConfigError(f"mavlink.serial_baud = {cfg.serial_baud} is out of range — e.g. 57600 or 921600")
    if not (math.isfinite(cfg.device_rate_hz) and 1 <= cfg.device_rate_hz <= 2000):
        raise ConfigError(f"device.rate_hz = {cfg.device_rate_hz} is out of range — use the MTi's output rate, "
                          "1..2000 Hz (e.g. 100 or 400)")
    if not (math.isfinite(cfg.rate_hz) and 0.1 <= cfg.rate_hz):
        raise ConfigError(f"mavlink.rate_hz = {cfg.rate_hz} is out of range — use 0.1 Hz up to device.rate_hz")
    if cfg.rate_hz > cfg.device_rate_hz * (1 + 1e-9):
        raise ConfigError(f"mavlink.rate_hz = {cfg.rate_hz:g} exceeds the sensor rate device.rate_hz = "
                          f"{cfg.device_rate_hz:g} — lower the output rate (--rate) or raise the sensor rate "
                          "(--sensor-rate)")
    if cfg.odometry not in ("auto", "on", "off"):
        raise ConfigError(f"mavlink.odometry = {cfg.odometry!r} — use \"auto\" (while an autopilot is on the "
                          "link), \"on\" or \"off\"")
    if cfg.odometry_frame not in ("frd", "ned"):
        raise ConfigError(f"mavlink.odometry_frame = {cfg.odometry_frame!r} — use \"frd\" (heading from an "
                          "arbitrary origin) or \"ned\" (heading referenced to magnetic north)")
    if not (math.isfinite(cfg.odometry_rate_hz) and 0.1 <= cfg.odometry_rate_hz):
        raise ConfigError(f"mavlink.odometry_rate_hz = {cfg.odometry_rate_hz} is out of range — use 0.1 Hz up to "
                          "device.rate_hz")
    if cfg.odometry_rate_hz > cfg.device_rate_hz * (1 + 1e-9):
        raise ConfigError(f"mavlink.odometry_rate_hz = {cfg.odometry_rate_hz:g} exceeds the sensor rate "
                          f"device.rate_hz = {cfg.device_rate_hz:g} — lower it (--odometry-rate) or raise the "
                          "sensor rate (--sensor-rate)")
    import ipaddress

    for peer in cfg.allow_peers:
        try:
            ipaddress.ip_address(peer)
        except (ValueError, TypeError):
            raise ConfigError(f"mavlink.allow_peers has {peer!r} — list IP addresses, e.g. [\"127.0.0.1\", "
                              "\"192.168.1.10\"]") from None
    if cfg.monitor_system_id == cfg.system_id and not cfg.standalone:
        import logging

        logging.getLogger(__name__).warning(
            "mavlink.monitor_system_id = system_id = %d: with an autopilot on the link, ground stations will mix "
            "the bridge's ATTITUDE with the autopilot's", cfg.system_id)
    if not (math.isfinite(cfg.status_rate_hz) and 0 <= cfg.status_rate_hz <= 10):
        raise ConfigError(f"mavlink.status_rate_hz = {cfg.status_rate_hz} is out of range — use 0 (off) .. 10 Hz")
    if cfg.signing_key_file:
        from .signing import SigningKeyError, load_key

        try:
            load_key(cfg.signing_key_file)
        except SigningKeyError as exc:
            raise ConfigError(f"mavlink.signing_key_file: {exc}") from None
    if not (cfg.record_max_file_mb > 0):
        raise ConfigError(f"record.max_file_mb = {cfg.record_max_file_mb} must be > 0, e.g. 64")
    if cfg.record_max_files < 2:
        raise ConfigError(f"record.max_files = {cfg.record_max_files} must be at least 2, e.g. 50")
    _check_estimator_params(cfg)


def _check_url(url: str) -> None:
    kinds = ("udpout:", "udpin:", "udp:", "udpbcast:", "tcp:", "tcpin:")
    if url.startswith("/") or url.startswith("COM"):
        return
    for kind in kinds:
        if url.startswith(kind):
            rest = url[len(kind):]
            host, sep, port = rest.rpartition(":")
            if not sep or not port.isdigit() or not 0 < int(port) < 65536 or not host:
                raise ConfigError(f"mavlink output {url!r}: write it as {kind}HOST:PORT, e.g. {kind}127.0.0.1:14550")
            return
    raise ConfigError(
        f"mavlink output {url!r} is not a connection string — use udpout:HOST:PORT, udpin:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyAMA0,921600"
    )


def _check_estimator_params(cfg: Config) -> None:
    import estimators

    try:
        est = estimators.make(cfg.estimator)
    except Exception as exc:
        raise ConfigError(f"estimator.name = {cfg.estimator!r} cannot be built: {exc}") from None
    known = {name for name, _ in _items(est)}
    for name, value in cfg.estimator_params.items():
        if name not in known:
            raise ConfigError(
                f"estimator.params.{name} is not a parameter of {cfg.estimator} — valid: {', '.join(sorted(known))}"
            )
        info = next(p for p in est.param_items() if p.name == name)
        if isinstance(value, str) and info.kind != "str":  # TOML "0.5": text where a number belongs (issue 13)
            raise ConfigError(f"estimator.params.{name} = {value!r} is text, but {name} is a {info.kind} — "
                              f"write the value without quotes, e.g. {name} = {info.default!r}")
        try:
            est.set_param(name, value)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"estimator.params.{name} = {value!r}: {exc}") from None


def _items(est) -> list[tuple[str, Any]]:
    items = est.param_items()
    if isinstance(items, dict):
        return list(items.items())
    return [(it[0], it[1]) for it in items]


def load(args) -> Config:
    """The configuration from ``args.config`` (if given) with the command-line flags over it, validated."""
    cfg = Config()
    path = getattr(args, "config", None)
    if path is None and Path(DEFAULT_PATH).is_file():
        path = DEFAULT_PATH
    if path:
        _from_toml(cfg, Path(path))
    _apply_flags(cfg, args)
    validate(cfg)
    return cfg


def add_arguments(parser) -> None:
    import argparse

    doc = __doc__ or ""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "configuration file (TOML; flags override it):\n" + doc[doc.index("    [device]"):].rstrip()
    parser.add_argument("--config", metavar="FILE",
                        help=f"TOML configuration file (flags override it); default {DEFAULT_PATH} when it exists")
    parser.add_argument("--device", metavar="PORT", help="the MTi's serial port (device.port)")
    parser.add_argument("--baud", type=int, metavar="N", help="the MTi's baud rate (device.baud)")
    parser.add_argument("--sensor-rate", type=float, metavar="HZ",
                        help="the MTi's output rate, Hz (device.rate_hz)")
    parser.add_argument("--mounting", metavar="ROT", help="sensor to FRD body rotation (device.mounting)")
    parser.add_argument("--mavlink", action="append", metavar="URL",
                        help="MAVLink output as a pymavlink connection string; repeat for several (mavlink.outputs)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="ATTITUDE output rate, Hz (mavlink.rate_hz)")
    parser.add_argument("--status-rate", type=float, metavar="HZ", help="ACF_STATUS rate, Hz (mavlink.status_rate_hz)")
    parser.add_argument("--standalone", action="store_true",
                        help="announce a generic autopilot, for a ground station with no vehicle (mavlink.standalone)")
    parser.add_argument("--system-id", type=int, metavar="ID", help="MAVLink system id (mavlink.system_id)")
    parser.add_argument("--component-id", type=int, metavar="ID", help="MAVLink component id (mavlink.component_id)")
    parser.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (mavlink.signing_key_file)")
    parser.add_argument("--monitor-system-id", type=int, metavar="ID",
                        help="system id of ATTITUDE* while an autopilot is on the link (mavlink.monitor_system_id)")
    parser.add_argument("--odometry", choices=("auto", "on", "off"),
                        help="ODOMETRY for the autopilot (mavlink.odometry)")
    parser.add_argument("--odometry-rate", type=float, metavar="HZ", help="ODOMETRY rate, Hz (mavlink.odometry_rate_hz)")
    parser.add_argument("--allow-peer", action="append", metavar="IP",
                        help="hear UDP peers at this address only; repeat for several (mavlink.allow_peers)")
    parser.add_argument("--estimator", metavar="NAME", help="estimator (estimator.name)")
    parser.add_argument("--param", action="append", metavar="NAME=VALUE",
                        help="estimator parameter; repeat for several (estimator.params)")
    parser.add_argument("--state-file", metavar="FILE", help="where accepted parameter values persist (state.file)")
    parser.add_argument("--record", metavar="DIR", help="record raw bytes and estimates into DIR (record.dir)")
