"""The rigid body: physics a user of the closed loop relies on."""
import numpy as np

from estimators import rotations as rot
from sitl.sim.vehicle import GRAVITY_NED_M_S2, Pulse, Vehicle, VehicleParams


def test_constant_torque_from_rest_turns_by_half_alpha_t_squared():
    v = Vehicle(VehicleParams(inertia_kg_m2=(0.02, 0.02, 0.04), torque_limit_n_m=(1, 1, 1)))
    for _ in range(100):
        v.step([0.01, 0.0, 0.0], 0.005)  # α = 0.5 rad/s² for 0.5 s
    roll = rot.quat_to_euler(v.state.quat_wxyz)[0]
    assert abs(roll - 0.5 * 0.5 * 0.5**2) < 1e-6


def test_torque_free_spin_conserves_angular_momentum_in_earth_frame():
    v = Vehicle(VehicleParams(inertia_kg_m2=(0.02, 0.03, 0.05)), rates_rad_s=[1.0, 2.0, 0.5])
    inertia = np.array([0.02, 0.03, 0.05])

    def h_earth():
        return rot.quat_rotate(v.state.quat_wxyz, inertia * v.state.rates_rad_s)

    h0 = h_earth()
    for _ in range(2000):
        v.step([0, 0, 0], 0.002)
    assert np.linalg.norm(h_earth() - h0) < 1e-6 * np.linalg.norm(h0) + 1e-9


def test_commanded_torque_is_clipped_to_the_actuator_limit():
    v = Vehicle(VehicleParams(torque_limit_n_m=(0.1, 0.1, 0.1)))
    v.step([5.0, -5.0, 0.05], 0.01)
    assert np.allclose(v.applied_torque_n_m, [0.1, -0.1, 0.05])


def test_imu_at_rest_level_reads_minus_g_on_z_and_sees_the_external_acceleration():
    v = Vehicle(VehicleParams(external_accelerations=(Pulse(0.0, 2.0, (0.0, 3.0, 0.0)),)))
    gyr, acc, _ = v.imu()
    assert np.allclose(acc, -GRAVITY_NED_M_S2) and np.allclose(gyr, 0)
    while v.state.t_s < 1.0 - 1e-9:  # the pulse peaks at mid-pulse
        v.step([0, 0, 0], 0.01)
    _, acc, _ = v.imu()
    assert np.allclose(acc, [0.0, 3.0, -9.81], atol=1e-6)


def test_gust_tilts_an_uncontrolled_vehicle_and_is_zero_outside_its_window():
    gust = Pulse(0.5, 0.5, (0.02, 0.0, 0.0))
    v = Vehicle(VehicleParams(gusts=(gust,)))
    assert np.allclose(v.disturbance_torque(0.4), 0) and np.allclose(v.disturbance_torque(1.01), 0)
    while v.state.t_s < 1.5:
        v.step([0, 0, 0], 0.005)
    assert rot.quat_to_euler(v.state.quat_wxyz)[0] > 0.1
