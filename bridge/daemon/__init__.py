"""The bridge daemon: ``acf-bridge run`` (MTi in, ACF attitude out as MAVLink) and its service life.

- ``main``: the single-threaded poll loop (``acf-bridge run``), the device through
  ``bridge.xsens.session.MtiSession``, messages routed by type to the microservices below.
- one module per MAVLink microservice: ``telemetry`` (ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY; monitoring
  under its own system id beside an autopilot), ``parameters`` (PARAM_* and PARAM_ERROR over the
  estimator's parameters, persisted), ``commands`` (COMMAND_LONG / COMMAND_INT: reset, message intervals,
  AUTOPILOT_VERSION), ``status`` (HEARTBEAT in and out, STATUSTEXT, ACF_STATUS, health), ``timesync``
  (TIMESYNC both ways, the autopilot's clock).
- ``clock``: each sample's stamp from the MTi's own clock; ``wire``: safe field values and the fast packer.
- ``config``: the TOML file and the flags over it; every key and its default are in its docstring.
- ``mavlink_io``: several pymavlink connection strings at once (serial TELEM and UDP to a GCS), each
  retried and reported, none fatal; the peers allow-list.
- ``signing``: MAVLink 2 signing with a key file, verified before anything is stored, timestamps persisted.
- ``sdnotify``: READY / WATCHDOG / STATUS / STOPPING to ``$NOTIFY_SOCKET``.
- ``record``: ``--record DIR``, raw bytes and estimates, crash-safe, rotated.
- ``service``: ``acf-bridge install-service`` writes ``bridge/acf-bridge.service``.

Quick start on a bench (QGroundControl listening on UDP 14550)::

    acf-bridge run --device /dev/ttyUSB0 --baud 921600 --sensor-rate 400 --standalone \\
        --mavlink udpout:127.0.0.1:14550

On a vehicle, to the autopilot's TELEM2 and a ground station at once::

    acf-bridge run --config /etc/acf-bridge/config.toml \\
        --mavlink /dev/ttyAMA0,921600 --mavlink udpout:192.168.1.10:14550

As a service: ``sudo acf-bridge install-service && sudo systemctl enable --now acf-bridge`` (install the
package where the unit's dynamic user can read it, e.g. a virtualenv under /opt, not under /root or /home:
the unit sets ProtectHome=yes).
"""
