"""One way to run an estimator over a recording: ``run_estimator(recording, name, params)``.

``acf-bridge replay`` (sitl/replay.py), the BROAD benchmark (sitl/evaluation/broad.py) and the thesis experiments
all run an estimator the same way, here: the recording's sensor-frame samples are rotated into the FRD body
frame once, by the mounting (default: the one the recording's loader declares), the estimator's batch kernel runs
over them, and the NED-from-body attitude is turned back into the NED-from-sensor orientation that a recording's
reference describes, ``q_ned_from_body ⊗ q_body_from_sensor``.

``make_estimator(name, params)`` builds a project estimator (``estimators.make``) or a benchmark peer
(``sitl.evaluation.peers``: vqf, imufusion, …) by name, with errors that list the valid names.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["BodySamples", "EstimatorRun", "body_samples", "make_estimator", "run_estimator"]


@dataclass(frozen=True)
class BodySamples:
    """A recording's samples rotated into the FRD body frame, ready for an estimator's ``batch``."""

    gyr_rad_s: np.ndarray           # (N, 3) body frame
    acc_m_s2: np.ndarray            # (N, 3) body frame
    mag: np.ndarray                 # (N, 3) body frame, the recording's unit
    dt_s: np.ndarray                # (N,) sample intervals
    q_body_from_sensor: np.ndarray  # (4,) the mounting used


@dataclass(frozen=True)
class EstimatorRun:
    """The result of one estimator over one recording."""

    quat_wxyz: np.ndarray           # (N, 4) the sensor frame's orientation, NED from sensor
    series: Any                     # the estimator's AttitudeSeries: NED from FRD body (its quat_wxyz the
                                    # sensor's after run_estimator(in_place=True))
    q_body_from_sensor: np.ndarray  # (4,) the mounting used
    seconds: float                  # wall time of the estimator's batch alone


def make_estimator(name: str, params: dict[str, Any] | None = None, *, peers: bool = True):
    """A project estimator or (``peers``) a benchmark peer by name, its parameters overridden by ``params``
    (validated)."""
    import estimators

    params = dict(params or {})
    if peers:
        from sitl.evaluation import peers as peer_mod

        if name in peer_mod.PEER_NAMES:
            return peer_mod.make_peer(name, **params)
    if name not in estimators.NAMES:
        also = ""
        if peers:
            also = f"; peers (pip install 'acf-bridge[bench]'): {', '.join(peer_mod.PEER_NAMES)}"
        raise ValueError(f"unknown estimator {name!r}; ours: {', '.join(estimators.NAMES)}{also}")
    try:
        return estimators.make(name, **params)
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"estimator {name}: {exc}") from exc


def body_samples(recording, mounting: np.ndarray | None = None, in_place: bool = False) -> BodySamples:
    """``recording``'s samples in the body frame: the one frame change, sensor → body, by ``mounting`` (the
    body-from-sensor quaternion) or else the recording's declared ``q_body_from_sensor``. numpy only (no
    estimator kernel): ``acf-bridge replay`` runs it in its loading thread while numba starts.

    ``in_place``: the recording's own arrays are rotated (no second copy of a long recording; the recording's
    IMU arrays are then in the body frame: for a caller that loaded it for this run alone)."""
    from estimators.rotations import sensor_to_body

    q_bs = recording.q_body_from_sensor if mounting is None else np.asarray(mounting, dtype=np.float64)
    rows = (recording.gyr_rad_s, recording.acc_m_s2, recording.mag)

    def own(v) -> bool:  # rotatable in place: writable, float64, and no other field's memory
        return (v.flags.writeable and v.flags.c_contiguous and v.dtype == np.float64
                and not any(np.may_share_memory(v, w) for w in rows if w is not v))

    gyr, acc, mag = (sensor_to_body(v, q_bs, out=v if in_place and own(v) else None) for v in rows)
    return BodySamples(gyr, acc, mag, recording.dt_s(), q_bs)


def run_estimator(recording, name: str, params: dict[str, Any] | None = None,
                  mounting: np.ndarray | None = None, estimator=None, body: BodySamples | None = None,
                  in_place: bool = False) -> EstimatorRun:
    """Run estimator ``name`` (or the ready ``estimator``) over ``recording`` in its body frame.

    ``mounting``: the body-from-sensor quaternion to use instead of the recording's ``q_body_from_sensor``;
    ``body``: the samples already rotated by ``body_samples(recording, mounting)`` (not rotated again);
    ``in_place``: the sensor's quaternion is written over the body's in the estimator's output, so that
    ``series.quat_wxyz`` is ``quat_wxyz`` (no second (N, 4) array: for a caller that needs only the sensor's, as
    ``acf-bridge replay``).
    """
    from estimators.rotations import body_to_sensor_quat

    est = estimator if estimator is not None else make_estimator(name, params)
    if body is None:
        body = body_samples(recording, mounting)
    start = time.perf_counter()
    series = est.batch(body.gyr_rad_s, body.acc_m_s2, body.mag, body.dt_s)
    seconds = time.perf_counter() - start
    log.debug("%s over %s: %d samples in %.3f s", name, getattr(recording, "name", "?"), len(body.dt_s), seconds)
    q_bs = body.q_body_from_sensor
    q_sensor = body_to_sensor_quat(series.quat_wxyz, q_bs, out=series.quat_wxyz if in_place else None)
    return EstimatorRun(q_sensor, series, q_bs, seconds)
