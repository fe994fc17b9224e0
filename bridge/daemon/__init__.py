"""The bridge daemon: ``acf-bridge run`` (MTi in, ACF attitude out as MAVLink) and its service life.

- ``main``: the single-threaded poll loop (``acf-bridge run``), the device through
  ``bridge.xsens.session.MtiSession``, decimation by the device clock, health for HEARTBEAT.
- ``config``: the TOML file and the flags over it; every key and its default are in its docstring.
- ``mavlink_io``: several pymavlink connection strings at once (serial TELEM and UDP to a GCS), each
  retried and reported, none fatal.
- ``messages``: HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION, STATUSTEXT (chunked), ACF_STATUS (``mavlink_defs``).
- ``params``: the parameter microservice over the estimator's parameters, persisted; the reset command.
- ``signing``: MAVLink 2 signing with a key file; unsigned PARAM_SET / COMMAND_LONG ignored and counted.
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
