"""The closed loop: a simulated vehicle flown on the daemon's own attitude, through the whole chain.

The vehicle consumes what an autopilot consumes: the daemon's ODOMETRY (331; ``q`` the body's attitude, the
body rates), as PX4's EKF2 and ArduPilot's ExternalNav take it. ``ClosedLoopConfig.attitude_stream`` says
which stream: ``"odometry"`` (only ODOMETRY; a daemon that sends none fails the run), ``"attitude_quaternion"``
(the monitoring stream), or ``"auto"`` (the default: ODOMETRY as soon as the daemon sends one, and from then
on only it; ATTITUDE_QUATERNION while it sends none, for a daemon without ODOMETRY out). The result says
which stream the flight was flown on (``stream["flown_on"]``).

Each simulation step (``dt = 1/imu_rate_hz``, paced on the wall clock at ``speed``):

1. the controller takes the newest estimate of that stream the receiver holds, aged on the simulated clock
   (now minus the time of the newest sample fed when it arrived, so a harness process that the machine
   stalls for a moment does not age it), and computes a torque;
2. the vehicle integrates one step under that torque, the gusts and the external accelerations;
3. the IMU sample is synthesised from the vehicle's true state (body frame → the MTi's z-up sensor frame by
   ``MOUNTING_Z_UP``, which the daemon undoes with its configured mounting), with the MTi-class noise, bias
   and drift of ``sitl.sim.imu_model``, and written by the emulator as an MTData2 frame to the daemon.

The daemon runs as its own process (as systemd would start it) and its MAVLink peer is a simulated PX4
autopilot (``sitl.autopilot_sim``, as on a vehicle: the daemon sends it what it sends an autopilot), so every
fault of the chain shows in the flight. The same plan is flown a second time in-process on the true
attitude (no chain, no delay): the report puts the two side by side. The verdict:

- every 20° step settles into ``settle_band_deg`` within ``AttitudeController.settling_bound_s`` (from the
  design, printed), measured on the **true** attitude of the vehicle flown on the chain;
- the true attitude stays within ``hold_bound_deg`` of the setpoint while gusts and external accelerations
  act;
- the attitude stream never goes stale (the controller flags it lost after ``stale_after_s``); a daemon
  stopped mid-flight therefore fails with the time it went silent and how far the vehicle then drifted;
- the daemon's estimate agrees with the truth (the replay comparison's thresholds, same code), judged on the
  stream the vehicle flew on.

With an INPUT (``reference_trajectory``), the setpoint is not the plan of steps but the attitude of the
recording's reference, for the vehicle's body (``q_ref ⊗ q_body_from_sensor⁻¹``, the loader's mounting),
resampled to the control rate (normalised linear interpolation of the quaternions); the vehicle starts at its
first sample, without gusts. The verdict then is the tracking error (true attitude against the setpoint, RMSE
and max after ``tracking_warmup_s``) of the flight on the daemon against the flight on the truth: it may
exceed the truth's by at most ``tracking_rmse_margin_deg`` (RMSE) and ``tracking_max_margin_deg`` (max), the
bound the report prints; the stream and estimate-vs-truth checks are as above.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from estimators import rotations as rot
from sitl.sim.controller import AttitudeController, ControllerParams, Setpoint, default_plan
from sitl.sim.vehicle import FIELD_NED_UT, Pulse, Vehicle, VehicleParams

log = logging.getLogger(__name__)

FIELD_UT = float(np.linalg.norm(FIELD_NED_UT))  # the simulated earth field's strength, µT


def default_disturbances(short: bool = False) -> VehicleParams:
    """Gusts (body torques) and a shove (NED acceleration) after the steps of ``default_plan``."""
    if short:
        return VehicleParams(gusts=(Pulse(4.0, 1.0, (0.12, -0.08, 0.0)),))
    return VehicleParams(
        gusts=(Pulse(12.5, 1.0, (0.12, 0.0, 0.0)), Pulse(14.0, 1.0, (0.0, -0.12, 0.04))),
        external_accelerations=(Pulse(15.5, 1.0, (0.0, 3.0, 0.0)),),
    )


@dataclass(frozen=True)
class ClosedLoopConfig:
    imu_rate_hz: float = 200.0
    """Simulation and IMU sample rate, Hz."""
    output_rate_hz: float = 100.0
    """The daemon's ATTITUDE_QUATERNION rate, Hz."""
    speed: float = 1.0
    """Simulated seconds per wall-clock second."""
    hold_bound_deg: float = 5.0
    """Largest true attitude error allowed while a disturbance acts, degrees."""
    short: bool = False
    """Fly the short plan (one roll step and back, one gust) instead of the full one."""
    stop_daemon_at_s: float | None = None
    """Fault injection: stop the daemon at this simulated time, s."""
    seed: int = 1
    """Seed of the IMU model's noise."""
    attitude_stream: str = "auto"
    """The daemon's stream the vehicle flies on: "odometry", "attitude_quaternion" or "auto" (see the module)."""
    tracking_rmse_margin_deg: float = 1.0
    """Trajectory (INPUT) flights: how much the daemon flight's tracking RMSE may exceed the truth flight's, °."""
    tracking_max_margin_deg: float = 3.0
    """Trajectory (INPUT) flights: how much the daemon flight's largest tracking error may exceed the truth's, °."""
    tracking_warmup_s: float = 1.0
    """Trajectory (INPUT) flights: seconds left out of the tracking error (the estimator's start-up)."""


class TrajectoryError(ValueError):
    """The INPUT cannot be flown as a setpoint trajectory (no reference attitude)."""


@dataclass(frozen=True)
class Trajectory:
    """A setpoint attitude per control step: ``t_s`` (from 0, ``1/rate``) and ``quat_wxyz`` (NED from body)."""

    name: str
    t_s: np.ndarray
    quat_wxyz: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if self.t_s.size else 0.0


def reference_trajectory(recording, rate_hz: float, duration_s: float | None = None) -> Trajectory:
    """The recording's reference attitude, for the vehicle body, at ``rate_hz`` (see the module docstring)."""
    ref = getattr(recording, "ref_quat_wxyz", None)
    name = getattr(recording, "name", "input")
    if ref is None:
        raise TrajectoryError(f"{name}: the recording has no reference attitude to fly as a setpoint trajectory; "
                              "give an input with one (e.g. scenario:steps, scenario:sine?axis=x, a BROAD trial) "
                              "or no INPUT for the default plan of steps and gusts")
    t = np.asarray(recording.t_s, dtype=float)
    t = t - t[0]
    q = rot.quat_mul(np.asarray(ref, dtype=float), rot.quat_conj(recording.q_body_from_sensor))
    good = np.all(np.isfinite(q), axis=1)
    if good.sum() < 2:
        raise TrajectoryError(f"{name}: the reference attitude has fewer than two finite samples")
    t, q = t[good], q[good]
    # one hemisphere along the path, so that interpolating between neighbours never takes the long way
    flips = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    end = t[-1] if duration_s is None else min(t[-1], duration_s)
    tg = np.arange(int(math.floor(end * rate_hz + 1e-9)) + 1) / rate_hz
    k = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, len(t) - 2)
    w = np.clip((tg - t[k]) / np.maximum(t[k + 1] - t[k], 1e-12), 0.0, 1.0)[:, None]
    qg = rot.quat_normalize((1.0 - w) * q[k] + w * q[k + 1])
    return Trajectory(name, tg, qg)


@dataclass
class Flight:
    """The log of one flight: per step the true attitude, the setpoint and the controller's view."""

    t_s: list = field(default_factory=list)
    q_true: list = field(default_factory=list)
    q_set: list = field(default_factory=list)
    error_deg: list = field(default_factory=list)
    stream_lost: list = field(default_factory=list)
    gyr_sensor: list = field(default_factory=list)  # what was fed to the emulator (chain flights)
    overruns: int = 0

    def arrays(self) -> SimpleNamespace:
        return SimpleNamespace(t_s=np.asarray(self.t_s), q_true=np.asarray(self.q_true).reshape(-1, 4),
                               q_set=np.asarray(self.q_set).reshape(-1, 4), error_deg=np.asarray(self.error_deg),
                               stream_lost=np.asarray(self.stream_lost, dtype=bool),
                               gyr_sensor=np.asarray(self.gyr_sensor).reshape(-1, 3))


@dataclass
class ClosedLoopResult:
    settling_bound_s: float
    hold_bound_deg: float
    steps: list
    hold_max_deg: dict
    stream: dict
    events: list
    passed: bool
    failures: list
    chain: SimpleNamespace | None = None
    truth: SimpleNamespace | None = None
    comparison: object = None
    tracking: dict = field(default_factory=dict)  # trajectory (INPUT) flights only

    def to_json(self) -> dict:
        from sitl.harness.compare import _plain

        stream = dict(self.stream)
        return _plain({
            "mode": "closed-loop",
            "messages": stream.pop("messages", {}),
            "rate_hz": stream.pop("rate_hz", None),
            "latency_ms": stream.pop("latency_ms", {}),
            "attitude_error_deg": stream.pop("attitude_error_deg", {}),
            "lost_samples": stream.pop("lost_samples", None),
            "passed": self.passed,
            "failures": self.failures,
            "settling_bound_s": self.settling_bound_s,
            "hold_bound_deg": self.hold_bound_deg,
            "steps": self.steps,
            "hold_max_deg": self.hold_max_deg,
            "events": self.events,
            **({"tracking": self.tracking} if self.tracking else {}),
            **stream,
        })


def _imu_model(seed: int, rate_hz: float, n: int):
    """The MTi-class IMU model of ``sitl.sim.imu_model`` (preset ``mti``: noise, bias, bias drift, ranges) as a
    per-step function ``(k, gyr, acc, mag) -> (gyr, acc, mag)``.

    ``imu_model.measure`` works on whole arrays; with ideal sensor dynamics its errors are additive, so they are
    drawn once for the flight (``measure`` on zero signals) and added step by step, then clipped at the
    model's ranges as ``measure`` would.
    """
    from sitl.sim import imu_model

    model = imu_model.ImuModel.preset("mti")
    zeros = np.zeros((n, 3))
    err = imu_model.measure(model, zeros, zeros, zeros, rate_hz, np.random.default_rng(seed))

    def apply(k: int, gyr, acc, mag):
        return (np.clip(gyr + err.gyr_rad_s[k], -model.gyr_range_rad_s, model.gyr_range_rad_s),
                np.clip(acc + err.acc_m_s2[k], -model.acc_range_m_s2, model.acc_range_m_s2),
                np.clip(mag + err.mag_ut[k], -model.mag_range_ut, model.mag_range_ut))

    return apply


def fly(plan: list[Setpoint], duration_s: float, vehicle_params: VehicleParams, config: ClosedLoopConfig,
        controller_params: ControllerParams | None = None, chain=None, imu=None,
        trajectory: Trajectory | None = None) -> Flight:
    """Fly the plan: on the chain's attitude when ``chain`` is given (real time at ``config.speed``, the IMU
    samples through ``imu``, see ``_imu_model``), else on the true attitude (as fast as it computes).
    With ``trajectory`` (sampled at ``config.imu_rate_hz``), its attitude is the setpoint at every step
    instead, and the vehicle starts at its first sample."""
    dt = 1.0 / config.imu_rate_hz
    vehicle = Vehicle(vehicle_params, quat_wxyz=None if trajectory is None else trajectory.quat_wxyz[0])
    ctrl = AttitudeController(vehicle_params.inertia_kg_m2, vehicle_params.torque_limit_n_m, controller_params)
    flight = Flight()
    q_sensor_from_body = rot.quat_conj(rot.MOUNTING_Z_UP)
    k_set, n_steps = 0, int(round(duration_s / dt))
    model = imu
    wall0 = time.monotonic()
    stopped = False
    overruns = 0
    for n in range(n_steps):
        t = n * dt
        if trajectory is not None:
            ctrl.track(trajectory.quat_wxyz[min(n, len(trajectory.quat_wxyz) - 1)])
        while trajectory is None and k_set < len(plan) and plan[k_set].t_s <= t + 1e-9:
            ctrl.set_setpoint(plan[k_set].quat_wxyz)
            k_set += 1
        if chain is None:
            tau = ctrl.update(vehicle.state.quat_wxyz, vehicle.state.rates_rad_s, 0.0, dt)
        else:
            if config.stop_daemon_at_s is not None and not stopped and t >= config.stop_daemon_at_s:
                chain.stop_daemon()
                stopped = True
            latest = chain.receiver.latest(config.attitude_stream)
            if latest is None:
                # before the first estimate arrives, hold still (zero torque) without declaring a loss
                tau = np.zeros(3)
                ctrl.stream_lost = False
            else:
                _, q_est, rates_est, sim_t_at_receipt = latest
                # aged on the simulated clock: the newest sample fed when it arrived was at sim_t_at_receipt
                tau = ctrl.update(q_est, rates_est, t - sim_t_at_receipt, dt)
        vehicle.step(tau, dt)
        flight.t_s.append(vehicle.state.t_s)
        flight.q_true.append(vehicle.state.quat_wxyz)
        flight.q_set.append(ctrl._setpoint_q)
        flight.error_deg.append(math.degrees(np.linalg.norm(ctrl.error_rotvec(vehicle.state.quat_wxyz))))
        flight.stream_lost.append(ctrl.stream_lost)
        if chain is not None:
            gyr, acc, mag = vehicle.imu()
            gyr_s, acc_s, mag_s = rot.quat_rotate(q_sensor_from_body, np.stack([gyr, acc, mag]))  # body → sensor
            if model is not None:
                gyr_s, acc_s, mag_s = model(n, gyr_s, acc_s, mag_s)
            # the MTi reports the field in a.u. (the field at its calibration reads 1): the simulated earth's
            chain.feed(vehicle.state.t_s, gyr_s, acc_s, mag_s / FIELD_UT)
            chain.receiver.sim_time_s = vehicle.state.t_s
            flight.gyr_sensor.append(gyr_s)
            # pace: the sample of simulated time t+dt leaves at wall0 + (t+dt)/speed
            wait = wall0 + (n + 1) * dt / config.speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.05:
                overruns += 1
    if chain is not None and overruns:
        log.warning("closed loop: %d steps ran more than 50 ms behind the wall clock (machine busy)", overruns)
    flight.overruns = overruns
    return flight


def _settling(flight: SimpleNamespace, plan: list[Setpoint], ends: list[float], band_deg: float) -> list[float]:
    """Per setpoint after the first: the time from the step until the error stays inside the band (inf if
    it never does before the next event)."""
    out = []
    for i, sp in enumerate(plan[1:], start=1):
        end = min([e for e in ends if e > sp.t_s + 1e-9] + [flight.t_s[-1]])
        w = (flight.t_s >= sp.t_s) & (flight.t_s < end)
        err = flight.error_deg[w]
        outside = np.flatnonzero(err > band_deg)
        if outside.size == 0:
            out.append(0.0)
        elif outside[-1] == err.size - 1:
            out.append(math.inf)
        else:
            out.append(float(flight.t_s[w][outside[-1] + 1] - sp.t_s))
    return out


def _tracking(flight: SimpleNamespace, warmup_s: float) -> dict:
    w = flight.t_s >= warmup_s
    e = flight.error_deg[w]
    return {"rmse_deg": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            "max_deg": float(e.max()) if e.size else math.nan}


def evaluate(plan, duration_s, vehicle_params, config, chain_flight: Flight, truth_flight: Flight,
             controller: AttitudeController, chain=None, trajectory: Trajectory | None = None) -> ClosedLoopResult:
    c, tr = chain_flight.arrays(), truth_flight.arrays()
    band = controller.params.settle_band_deg
    bound = controller.settling_bound_s(20.0)
    disturbances = list(vehicle_params.gusts) + list(vehicle_params.external_accelerations)
    ends = [sp.t_s for sp in plan] + [d.start_s for d in disturbances]
    settle_chain = _settling(c, plan, ends, band)
    settle_truth = _settling(tr, plan, ends, band)
    failures, events = [], []
    steps = []
    for sp, s_c, s_t in zip(plan[1:], settle_chain, settle_truth):
        steps.append({"t_s": sp.t_s, "target_rpy_deg": list(sp.euler_rpy_deg), "settle_s": s_c, "truth_settle_s": s_t})
        if not s_c <= bound:
            what = f"settled in {s_c:.2f} s"
            if math.isinf(s_c):
                after = (c.t_s >= sp.t_s) & (c.error_deg <= band)
                what = "never settled"
                if after.any():
                    t_in = c.t_s[np.flatnonzero(after)[0]]
                    out = np.flatnonzero((c.t_s > t_in) & (c.error_deg > band))
                    if out.size:
                        what = f"reached the ±{band:g}° band at {t_in:.2f} s, then left it at {c.t_s[out[0]]:.2f} s"
            failures.append(f"step at {sp.t_s:g} s to {sp.euler_rpy_deg}: {what} (bound {bound:.2f} s)")
    tracking: dict = {}
    if trajectory is not None:
        on_chain, on_truth = _tracking(c, config.tracking_warmup_s), _tracking(tr, config.tracking_warmup_s)
        tracking = {
            "input": trajectory.name, "warmup_s": config.tracking_warmup_s, "chain": on_chain, "truth": on_truth,
            "bound_rmse_deg": on_truth["rmse_deg"] + config.tracking_rmse_margin_deg,
            "bound_max_deg": on_truth["max_deg"] + config.tracking_max_margin_deg,
        }
        for what, key, bound_key in (("RMSE", "rmse_deg", "bound_rmse_deg"), ("max", "max_deg", "bound_max_deg")):
            if not on_chain[key] <= tracking[bound_key]:
                failures.append(f"tracking error {what} {on_chain[key]:.2f}° on the daemon exceeds the bound "
                                f"{tracking[bound_key]:.2f}° (the truth flight's {on_truth[key]:.2f}° + margin)")
    hold = {"chain": 0.0, "truth": 0.0}
    for d in disturbances:
        w_c = (c.t_s >= d.start_s) & (c.t_s <= d.end_s + 0.5)
        w_t = (tr.t_s >= d.start_s) & (tr.t_s <= d.end_s + 0.5)
        if w_c.any():
            hold["chain"] = max(hold["chain"], float(c.error_deg[w_c].max()))
        if w_t.any():
            hold["truth"] = max(hold["truth"], float(tr.error_deg[w_t].max()))
    if disturbances and hold["chain"] > config.hold_bound_deg:
        failures.append(f"under gusts the attitude strayed {hold['chain']:.1f}° from the setpoint (bound {config.hold_bound_deg:g}°)")
    lost_at = np.flatnonzero(c.stream_lost)
    if lost_at.size:
        t_lost = float(c.t_s[lost_at[0]])
        after = c.t_s >= t_lost
        drift = float(c.error_deg[after].max())
        events.append(f"attitude stream lost at {t_lost:.2f} s (no ATTITUDE_QUATERNION for "
                      f"{controller.params.stale_after_s:g} s); the vehicle then strayed up to {drift:.1f}° uncontrolled")
        failures.append(f"attitude stream lost at {t_lost:.2f} s: flight not controlled")
    stream: dict = {}
    cmp = None
    if chain is not None:
        received = chain.received()
        truth_rec = SimpleNamespace(
            name="closed loop", t_s=c.t_s, q_body_from_sensor=rot.MOUNTING_Z_UP, movement=None, gyr_rad_s=c.gyr_sensor,
            ref_quat_wxyz=rot.quat_mul(c.q_true, rot.MOUNTING_Z_UP),
        )
        from sitl.harness.compare import compare

        # the estimate is judged on the stream the vehicle flew on
        on_odometry = config.attitude_stream != "attitude_quaternion" and chain.receiver.streaming_odometry()
        cmp = compare(truth_rec, chain.write_log(), received, rate_hz=config.output_rate_hz, speed=config.speed,
                      warmup_s=0.5, stream_start_s=chain.stream_start_s(),
                      stream="odometry" if on_odometry else "attitude_quaternion")
        stream = {"messages": cmp.messages, "rate_hz": cmp.rate_hz, "latency_ms": cmp.latency_ms,
                  "attitude_error_deg": cmp.attitude_error_deg, "lost_samples": cmp.lost_samples,
                  "overruns": getattr(chain_flight, "overruns", 0),
                  "flown_on": "ODOMETRY" if on_odometry else "ATTITUDE_QUATERNION"}
        autopilot = getattr(chain, "autopilot", None)
        if autopilot is not None:  # the daemon's peer on the link: what the simulated autopilot heard from it
            heard = autopilot.counts()
            stream["autopilot_peer"] = {"heartbeats": heard.get("HEARTBEAT", 0), "odometry": heard.get("ODOMETRY", 0),
                                        "timesync": heard.get("TIMESYNC", 0)}
        if config.attitude_stream == "odometry" and not on_odometry:
            failures.append("the daemon sent no ODOMETRY: the vehicle had no attitude to fly on (is ODOMETRY out "
                            "on? or fly on attitude_stream='attitude_quaternion')")
        if lost_at.size == 0:
            failures += [f"estimate vs truth: {f}" for f in cmp.failures]
        events += chain.events()
    return ClosedLoopResult(bound, config.hold_bound_deg, steps, hold, stream, events, not failures, failures,
                            c, tr, cmp, tracking)


def run_closed_loop(config: ClosedLoopConfig, chain_factory, controller_params: ControllerParams | None = None,
                    plan: list[Setpoint] | None = None, duration_s: float | None = None,
                    vehicle_params: VehicleParams | None = None,
                    trajectory: Trajectory | None = None) -> ClosedLoopResult:
    """Fly on the truth, then on the chain that ``chain_factory(config)`` starts (a context manager).
    With ``trajectory`` (at ``config.imu_rate_hz``) the setpoint follows it for its duration, without gusts."""
    if trajectory is not None:
        plan = [Setpoint(0.0, (0.0, 0.0, 0.0))]  # no steps to settle: the trajectory is the setpoint
        duration_s = trajectory.duration_s
        vehicle_params = vehicle_params or VehicleParams()
    if plan is None:
        plan, default_duration = default_plan(config.short)
        duration_s = duration_s or default_duration
    vehicle_params = vehicle_params or default_disturbances(config.short)
    truth = fly(plan, duration_s, vehicle_params, config, controller_params, trajectory=trajectory)
    imu = _imu_model(config.seed, config.imu_rate_hz, int(round(duration_s * config.imu_rate_hz)))
    with chain_factory(config) as chain:
        flown = fly(plan, duration_s, vehicle_params, config, controller_params, chain=chain, imu=imu,
                    trajectory=trajectory)
        chain.settle()
        controller = AttitudeController(vehicle_params.inertia_kg_m2, vehicle_params.torque_limit_n_m, controller_params)
        return evaluate(plan, duration_s, vehicle_params, config, flown, truth, controller, chain, trajectory)
