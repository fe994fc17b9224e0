"""Configuration: the TOML file, flags over it, and errors that name the key and the fix."""
from __future__ import annotations

import argparse

import pytest

from bridge.daemon import config
from daemon_support import ESTIMATOR


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    return p.parse_args(list(argv))


def test_flags_override_the_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(f"""
[device]
port = "/dev/ttyUSB3"
baud = 460800
rate_hz = 200
[estimator]
name = "{ESTIMATOR}"
[mavlink]
outputs = ["/dev/ttyAMA0,921600", "udpout:127.0.0.1:14550"]
rate_hz = 30
""")
    cfg = config.load(_args("--config", str(f), "--rate", "100", "--baud", "921600"))
    assert (cfg.device_port, cfg.device_baud, cfg.device_rate_hz) == ("/dev/ttyUSB3", 921600, 200)
    assert cfg.rate_hz == 100 and cfg.outputs == ["/dev/ttyAMA0,921600", "udpout:127.0.0.1:14550"]
    assert cfg.component_id_effective == 200  # MAV_COMP_ID_IMU by default
    cfg = config.load(_args("--config", str(f), "--standalone", "--mavlink", "udpin:0.0.0.0:14550"))
    assert cfg.component_id_effective == 1 and cfg.outputs == ["udpin:0.0.0.0:14550"]


@pytest.mark.parametrize("toml, key, fix", [
    ('[device]\nbaud = "fast"\n', "device.baud", "must be an integer"),
    ('[device]\nmounting = "sideways"\n', "device.mounting", "'z-up'"),
    ('[mavlink]\nsystem_id = 300\n', "mavlink.system_id", "1..255"),
    ('[mavlink]\nrate_hz = 0\n', "mavlink.rate_hz", "0.1 Hz up to device.rate_hz"),
    ('[mavlink]\noutputs = []\n', "mavlink.outputs", "at least one"),
    ('[mavlink]\nsigning_key_file = "/nonexistent/key"\n', "mavlink.signing_key_file", "create it with"),
    ('[estimator]\nname = "kalman9000"\n', "estimator.name", "choose one of"),
    ('[record]\nmax_file_mb = -1\n', "record.max_file_mb", "must be > 0"),
    ('[logging]\nlevel = 1\n', "[logging]", "valid sections"),
    ('[mavlink]\nodometry = "yes"\n', "mavlink.odometry", '"auto"'),
    ('[mavlink]\nodometry_frame = "enu"\n', "mavlink.odometry_frame", '"frd"'),
    ('[device]\nrate_hz = 20\n[mavlink]\nrate_hz = 20\nodometry_rate_hz = 50\n', "mavlink.odometry_rate_hz",
     "--odometry-rate"),
    ('[mavlink]\nallow_peers = ["gcs.local"]\n', "mavlink.allow_peers", "IP addresses"),
    ('[mavlink]\nmonitor_system_id = 0\n', "mavlink.monitor_system_id", "1..255"),
])
def test_each_wrong_value_names_its_key_and_the_fix(tmp_path, toml, key, fix):
    f = tmp_path / "c.toml"
    f.write_text(f'[estimator]\nname = "{ESTIMATOR}"\n' + toml if "[estimator]" not in toml else toml)
    with pytest.raises(config.ConfigError) as err:
        config.load(_args("--config", str(f)))
    assert key in str(err.value) and fix in str(err.value)


def test_an_estimator_parameter_is_validated_by_the_estimator(tmp_path):
    import estimators

    name, value = next((p.name, p.value) for p in estimators.make(ESTIMATOR).param_items()
                       if p.kind == "float" and p.lo is not None)
    with pytest.raises(config.ConfigError, match=f"estimator.params.{name}"):
        config.load(_args("--estimator", ESTIMATOR, "--param", f"{name}=-1e12"))
    cfg = config.load(_args("--estimator", ESTIMATOR, "--param", f"{name}={value}"))
    assert cfg.estimator_params[name] == pytest.approx(value)
