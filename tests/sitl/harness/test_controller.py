"""The attitude controller flown on the true attitude: the design the closed loop is judged against."""
import numpy as np

from sitl.sim.controller import AttitudeController, Setpoint
from sitl.sim.vehicle import Pulse, Vehicle, VehicleParams


def _fly(plan, duration_s, params=VehicleParams(), dt=0.005):
    v = Vehicle(params)
    c = AttitudeController(params.inertia_kg_m2, params.torque_limit_n_m)
    k, log = 0, []
    while v.state.t_s < duration_s:
        while k < len(plan) and plan[k].t_s <= v.state.t_s + 1e-9:
            c.set_setpoint(plan[k].quat_wxyz)
            k += 1
        v.step(c.update(v.state.quat_wxyz, v.state.rates_rad_s, 0.0, dt), dt)
        log.append((v.state.t_s, np.degrees(np.linalg.norm(c.error_rotvec(v.state.quat_wxyz)))))
    return c, np.array(log)


def test_a_20_degree_step_on_each_axis_settles_within_the_design_bound():
    for axis in range(3):
        rpy = [0.0, 0.0, 0.0]
        rpy[axis] = 20.0
        c, log = _fly([Setpoint(0.0, (0, 0, 0)), Setpoint(0.2, tuple(rpy))], 3.0)
        outside = log[(log[:, 0] > 0.2) & (log[:, 1] > c.params.settle_band_deg)]
        settle = outside[-1, 0] - 0.2
        assert 0.1 < settle < c.settling_bound_s(20.0), (axis, settle)


def test_a_gust_is_held_within_five_degrees_and_rejected_afterwards():
    params = VehicleParams(gusts=(Pulse(0.5, 1.0, (0.12, -0.12, 0.04)),))
    _, log = _fly([Setpoint(0.0, (0, 0, 0))], 3.0, params)
    assert 0.5 < log[:, 1].max() < 5.0
    assert log[log[:, 0] > 2.8, 1].max() < 1.0


def test_a_stale_estimate_commands_no_torque_and_flags_the_stream_lost():
    c = AttitudeController((0.02, 0.02, 0.04), (0.6, 0.6, 0.3))
    c.set_setpoint([np.cos(0.2), np.sin(0.2), 0, 0])
    assert np.any(c.update([1, 0, 0, 0], [0, 0, 0], 0.0, 0.005) != 0) and not c.stream_lost
    assert np.all(c.update([1, 0, 0, 0], [0, 0, 0], 1.0, 0.005) == 0) and c.stream_lost
