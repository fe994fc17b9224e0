"""The closed loop's consumer of ODOMETRY (common.xml 331), tested with messages packed by pymavlink.

A stand-in for the daemon integrates the gyro the vehicle's IMU gives it and sends the attitude as ODOMETRY,
and a deliberately wrong ATTITUDE_QUATERNION (the attitude turned by 90° about x) beside it: the vehicle
settles its steps only if it flies on ODOMETRY.
"""
from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from estimators import rotations as rot
from sitl.harness.closed_loop import ClosedLoopConfig, evaluate, fly
from sitl.harness.receiver import Receiver
from sitl.sim.controller import AttitudeController, default_plan
from sitl.sim.vehicle import VehicleParams

WRONG = rot.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), math.pi / 2)


class _Sender:
    """pymavlink packing (common.xml) onto a UDP socket towards the receiver."""

    def __init__(self, port: int):
        from pymavlink.dialects.v20 import common

        self.common = common
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.mav = common.MAVLink(self, srcSystem=1, srcComponent=200)

    def write(self, buf) -> None:
        self.sock.send(bytes(buf))

    def odometry(self, time_usec: int, q, rates) -> None:
        c = self.common
        nan = math.nan
        self.mav.odometry_send(time_usec, c.MAV_FRAME_LOCAL_FRD, c.MAV_FRAME_BODY_FRD, nan, nan, nan,
                               [float(v) for v in q], nan, nan, nan, *[float(v) for v in rates],
                               [1e-4] * 21, [nan] * 21, 0, c.MAV_ESTIMATOR_TYPE_VIO, 100)

    def attitude_quaternion(self, time_boot_ms: int, q, rates) -> None:
        self.mav.attitude_quaternion_send(time_boot_ms, *[float(v) for v in q], *[float(v) for v in rates])


class _GyroChain:
    """What ``fly`` needs of a chain: the receiver, and ``feed`` (here: integrate, send ODOMETRY at once)."""

    def __init__(self, receiver: Receiver, send_odometry: bool = True):
        self.receiver = receiver
        self.sender = _Sender(receiver.port)
        self.send_odometry = send_odometry
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.t_prev = 0.0

    def feed(self, t_s, gyr_sensor, acc, mag) -> None:
        w_body = rot.sensor_to_body(gyr_sensor, rot.MOUNTING_Z_UP)
        self.q = rot.quat_normalize(rot.quat_mul(self.q, rot.quat_exp(w_body * (t_s - self.t_prev))))
        self.t_prev = t_s
        if self.send_odometry:
            self.sender.odometry(int(t_s * 1e6), self.q, w_body)
        self.sender.attitude_quaternion(int(t_s * 1e3), rot.quat_mul(self.q, WRONG), w_body)

    def stop_daemon(self) -> None:
        raise AssertionError("not asked for in these tests")


@pytest.fixture
def receiver():
    rx = Receiver().start()
    yield rx
    rx.stop()


def test_the_receiver_keeps_odometry_and_auto_follows_it_once_it_arrives(receiver):
    tx = _Sender(receiver.port)
    q_att = np.array([1.0, 0.0, 0.0, 0.0])
    q_odo = rot.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.3)
    tx.attitude_quaternion(10, q_att, [0.0, 0.0, 0.0])
    deadline = time.monotonic() + 2.0
    while receiver.latest() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert receiver.latest("auto") is not None and receiver.latest("odometry") is None
    np.testing.assert_allclose(receiver.latest("auto")[1], q_att)
    tx.odometry(10_000, q_odo, [0.1, 0.2, 0.3])
    while not receiver.streaming_odometry() and time.monotonic() < deadline:
        time.sleep(0.01)
    _, q, rates, _ = receiver.latest("auto")
    np.testing.assert_allclose(q, q_odo, atol=1e-7)
    np.testing.assert_allclose(rates, [0.1, 0.2, 0.3], atol=1e-7)
    rows = receiver.data.odometry_array()
    assert rows.shape == (1, 12)
    assert rows[0, 1] == 10_000 and tuple(rows[0, 9:11]) == (tx.common.MAV_FRAME_LOCAL_FRD, tx.common.MAV_FRAME_BODY_FRD)
    with pytest.raises(ValueError, match="odometry"):
        receiver.latest("attitude")


def _fly(receiver, config, send_odometry=True):
    plan, duration_s = default_plan(short=True)
    params = VehicleParams()
    chain = _GyroChain(receiver, send_odometry=send_odometry)
    flown = fly(plan, duration_s, params, config, chain=chain)
    truth = fly(plan, duration_s, params, config)
    ctrl = AttitudeController(params.inertia_kg_m2, params.torque_limit_n_m)
    return evaluate(plan, duration_s, params, config, flown, truth, ctrl)


@pytest.mark.slow
def test_the_vehicle_flies_its_steps_on_odometry_and_not_on_the_monitoring_stream(receiver):
    # at real time: at ×3 the flight failed CI on an idle machine (a step left its settling band: the pacing of
    # a 3× faster simulation against the daemon's output is the fragile part, not the stamps, which follow ×3)
    result = _fly(receiver, ClosedLoopConfig(short=True, speed=1.0, attitude_stream="auto"))
    assert result.steps, "the short plan has steps"
    assert result.passed, result.failures
    for step in result.steps:
        assert step["settle_s"] <= result.settling_bound_s, step
    assert receiver.streaming_odometry() and receiver.data.counts["ODOMETRY"] > 500


@pytest.mark.slow
def test_flown_on_the_wrong_monitoring_stream_the_same_plan_fails(receiver):
    # the check above can fail: on the (deliberately wrong) ATTITUDE_QUATERNION the steps do not settle
    result = _fly(receiver, ClosedLoopConfig(short=True, speed=3.0, attitude_stream="attitude_quaternion"))
    assert result.steps
    assert not result.passed
    assert any("step at" in f for f in result.failures)
