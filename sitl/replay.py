"""``acf-bridge replay``: run an estimator over a recording, in batch, and write the attitude.

    acf-bridge replay INPUT --estimator NAME [--param KEY=VALUE ...] [--mounting SPEC] --output OUT.npz

INPUT is anything ``sitl.loaders.load`` accepts (a BROAD .npz/.hdf5/.mat trial, a PX4 .ulg, a raw Xsens
.bin, a .csv, ``scenario:NAME?k=v``, or ``default``). The sensor-frame samples are rotated into the FRD body
frame once, here, by the mounting (default: the one the loader declares), the estimator
(``estimators.make(NAME, **params)``) runs over them with its batch kernel, and OUT.npz receives

- ``t_s`` (N,): the recording's time;
- ``quat_wxyz`` (N, 4): the **sensor** frame's orientation relative to NED,
  ``q_ned_from_body ⊗ q_body_from_sensor``, comparable with the recording's reference;
- ``euler_rpy_rad`` (N, 3): roll, pitch, yaw (ZYX) of the **body** frame;
- ``rates_rad_s`` (N, 3): the bias-corrected body rates; ``q_body_from_sensor`` (4,): the mounting used;
- with ``--score``, when the recording has a reference: ``error_total_deg``, ``error_heading_deg``,
  ``error_inclination_deg`` per sample, and the BROAD-style RMSE (over ``movement`` where the recording marks it)
  is printed. Scoring is asked for, not done by default: a long log replayed for its attitude should not pay for
  it (half a second per million samples, and 24 MB more to write).

The rate it prints is the wall rate: samples over the time from the process's start (imports, load, estimator,
scoring, write) to the written file; ``benchmarks/bench_replay.py`` measures it against VQF behind the same contract.
Without ``--score`` the file is written while the estimator runs, chunk by chunk (``replay_to_npz``); with it, the
whole attitude is kept for the errors and written after (``replay``, ``write_npz``): the same members either way.
"""
from __future__ import annotations

import os
import sys

if "numpy" not in sys.modules:  # this process is the command: nothing imported numpy before it
    # One BLAS thread: replay calls no BLAS, but OpenBLAS starts a thread per core when numpy is imported and
    # that thread spins for a while, taking the second core from the loading thread (blas_thread_server in
    # ``perf``; wall time 0.15–0.5 s longer per run in four interleaved pairs on this loaded 2-core machine).
    # A user's own setting is kept.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import logging
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.errors import InputError, check_writable
from sitl.loaders import check_input, load, npz
from sitl.recording import Recording
from sitl.run_estimator import body_samples, make_estimator, run_estimator

log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    t_s: np.ndarray
    quat_wxyz: np.ndarray  # sensor frame relative to NED
    euler_rpy_rad: np.ndarray  # body frame
    rates_rad_s: np.ndarray
    q_body_from_sensor: np.ndarray
    errors_rad: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # total, heading, inclination
    rmse_deg: dict | None = None
    seconds: float = 0.0
    info: dict = field(default_factory=dict)


def parse_params(items: list[str] | None, estimator: str = "acf") -> dict[str, str]:
    """``["k=v", ...]`` → ``{"k": "v"}`` (values stay text; the estimator's parameters validate them)."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--param {item!r}", "not KEY=VALUE", f"write it as {example_param(estimator)}")
        out[key.strip()] = value.strip()
    return out


def example_param(estimator: str) -> str:
    """``--param NAME=VALUE`` with the first numeric parameter of ``estimator`` at its default: a real one."""
    import estimators

    try:
        items = estimators.make(estimator).param_items()
    except ValueError:
        items = estimators.make(estimators.DEFAULT).param_items()
    p = next((p for p in items if p.kind in ("float", "int")), items[0])
    return f"--param {p.name}={p.default:g}" if p.kind in ("float", "int") else f"--param {p.name}={p.default}"


def checked_estimator(name: str, params: dict):
    """``make_estimator`` (ours only) with its refusals as InputError naming the flag and the fix."""
    import estimators

    if name not in estimators.NAMES:
        raise InputError(f"--estimator {name}", f"unknown estimator {name!r}",
                         f"choose one of {', '.join(estimators.NAMES)}")
    try:
        return make_estimator(name, params, peers=False)
    except ValueError as exc:
        raise InputError(f"--param (estimator {name})", str(exc),
                         f"'acf-bridge replay --estimator {name} --list-params' lists the parameters") from exc


def params_table(est, name: str) -> str:
    """The parameters of one estimator: name, value, unit and doc, range; columns aligned to the widest."""
    items = est.param_items()
    rows = [(p.name, repr(p.value), p.doc, "" if p.lo is None and p.hi is None else f"[{p.lo}, {p.hi}]")
            for p in items]
    w_name = max([len("parameter")] + [len(r[0]) for r in rows])
    w_value = max([len("value")] + [len(r[1]) for r in rows])
    lines = [f"estimator {name}: {len(rows)} parameter(s); set one with {example_param(name)}",
             f"{'parameter':<{w_name}}  {'value':<{w_value}}  doc [range]"]
    lines += [f"{a:<{w_name}}  {b:<{w_value}}  {c}{' ' + d if d else ''}" for a, b, c, d in rows]
    return "\n".join(lines)


def replay(recording: Recording, estimator: str = "acf", params: dict | None = None,
           mounting: np.ndarray | None = None, built=None, score: bool = True, body=None) -> ReplayResult:
    """Run one estimator over a recording (batch, ``run_estimator``) and (``score``) score it against its
    reference.

    ``built``: the estimator ``estimator`` already made with ``params`` (not made twice); ``body``: the samples
    already in the body frame (``run_estimator.body_samples(recording, mounting)``)."""
    has_mag = recording.has_mag
    log.debug("replay %s: estimator %s with %s, mounting %s, magnetometer %s", recording.name, estimator,
              dict(params or {}) or "defaults", "the recording's" if mounting is None else np.round(mounting, 6).tolist(),
              "yes" if has_mag else "none (heading unobservable)")
    # in place: the body's quaternion is not written out, only the sensor's (one (N, 4) array less to fill)
    run = run_estimator(recording, estimator, params, mounting, estimator=built, body=body, in_place=True)
    result = ReplayResult(
        t_s=recording.t_s, quat_wxyz=run.quat_wxyz, euler_rpy_rad=np.asarray(run.series.euler_rpy_rad),
        rates_rad_s=np.asarray(run.series.rates_rad_s), q_body_from_sensor=run.q_body_from_sensor,
        seconds=run.seconds,
        info=_info(recording, estimator, params, has_mag),
    )
    if score and recording.ref_quat_wxyz is not None:
        from estimators.metrics import broad_errors_rad, broad_rmse_deg

        result.errors_rad = broad_errors_rad(run.quat_wxyz, recording.ref_quat_wxyz)
        result.rmse_deg = broad_rmse_deg(run.quat_wxyz, recording.ref_quat_wxyz, mask=recording.movement,
                                         errors_rad=result.errors_rad)
    log.info("replayed %s with %s: %d samples in %.3f s", recording.name, estimator, len(recording), run.seconds)
    return result


def _info(recording: Recording, estimator: str, params: dict | None, has_mag: bool) -> dict:
    return {"estimator": estimator, "params": dict(params or {}), "recording": recording.name,
            "samples": len(recording), "heading_observable": has_mag}


def _info_array(info: dict, rmse_deg: dict | None) -> np.ndarray:
    return np.array(json.dumps({**info, "rmse_deg": rmse_deg}))


def write_npz(result: ReplayResult, path: Path) -> None:
    arrays = {
        "t_s": result.t_s, "quat_wxyz": result.quat_wxyz, "euler_rpy_rad": result.euler_rpy_rad,
        "rates_rad_s": result.rates_rad_s, "q_body_from_sensor": result.q_body_from_sensor,
        "info": _info_array(result.info, result.rmse_deg),
    }
    if result.errors_rad is not None:
        total, heading, incl = result.errors_rad
        arrays.update(error_total_deg=np.degrees(total), error_heading_deg=np.degrees(heading),
                      error_inclination_deg=np.degrees(incl))
    path.parent.mkdir(parents=True, exist_ok=True)
    # Uncompressed: deflating ~100 MB of float64 noise per million samples took longer than everything else
    # together (3.8 s of 6.8 s) and saved little; np.load reads both alike. np.savez's file, without its copies
    # (sitl/loaders/npz.py).
    npz.write_arrays(path, arrays)


#: Samples per chunk of ``replay_to_npz``. Each hand-over wakes a thread, dear on this virtual machine: on a
#: million samples, loaded machine (load average 4.5), CPU seconds of the pipeline (median of 3) were 1.28 at 4096
#: rows, 1.08 at 16384, 1.02–1.08 at 32768, 0.95–0.99 at 65536, 0.95 at 131072 and 1.07 at 262144 (the buffers' own
#: fresh memory again, and a longer tail after the last chunk).
CHUNK_ROWS = 65536
#: Output buffers the kernel cycles through: while the writer thread finishes one, the kernel fills the next.
CHUNK_BUFFERS = 3


def replay_to_npz(recording: Recording, estimator: str, params: dict | None, built, body, path: Path,
                  chunk_rows: int = CHUNK_ROWS) -> float:
    """``replay`` without ``score``, and ``write_npz`` of its result, as one pipeline; the estimator's seconds.

    The same file: the batch kernel runs over the body-frame samples chunk by chunk (``Estimator.batch_into``,
    the state carried from chunk to chunk exactly as in one ``batch``), into a few reused output buffers, and a
    second thread takes each finished chunk — its Euler angles (``fill_euler``: the kernel leaves them out when
    the estimator has an ``attitude_kernel``), the sensor frame's quaternion, its rows into the file
    (``npz.NpzWriter``) — while the kernel runs the next chunk. The kernels release the GIL, and so do numpy's
    loops and the writes. Against the whole-recording path (one batch, then the sensor quaternion, then the
    write), on a million samples: no fresh 80 MB of output (about 0.1 s of first touches on this virtual
    machine), and the Euler angles (0.1 s), the sensor quaternion and the copies (0.1 s) and the write (0.15 s)
    leave the kernel's thread — 0.54 against 0.87 s in one process here. That needs the second core: on a machine
    whose cores are both busy the CPU spent is the same, and so, nearly, is the wall time
    (benchmarks/bench_replay.py --compare-tree times it against another commit in the same rounds)."""
    from estimators.rotations import body_to_sensor_quat

    n, has_mag = len(recording), recording.has_mag
    info = _info(recording, estimator, params, has_mag)
    q_bs = body.q_body_from_sensor
    rows = max(1, min(chunk_rows, n))
    f8 = np.dtype(np.float64)
    info_text = _info_array(info, None)
    members = {"t_s": (recording.t_s.shape, f8), "quat_wxyz": ((n, 4), f8), "euler_rpy_rad": ((n, 3), f8),
               "rates_rad_s": ((n, 3), f8), "q_body_from_sensor": (q_bs.shape, f8), "info": ((), info_text.dtype)}
    outputs = [np.empty((rows, built.OUTPUT_COLUMNS)) for _ in range(CHUNK_BUFFERS)]
    # the writer thread's contiguous rows, carved from one block: at 5 MB it gets huge pages (numpy asks for them
    # from 4 MiB), where three blocks of 1.5–2 MB took 1,300 first-touch faults more per replay
    scratch = np.empty(rows * 10)
    quat, euler, rates = (scratch[a * rows:b * rows].reshape(rows, b - a) for a, b in ((0, 4), (4, 7), (7, 10)))

    euler_left_out = built.attitude_kernel is not None  # else the kernel writes them (and no other kernel loads)

    def write_rows(chunk_out: np.ndarray, series) -> None:  # the writer thread: one finished chunk
        if euler_left_out:
            built.fill_euler(chunk_out)  # the Euler columns of series, left out by batch_into(euler=False)
        m = len(series)
        file.write("quat_wxyz", body_to_sensor_quat(series.quat_wxyz, q_bs, out=quat[:m]))
        for name, column_block, buf in (("euler_rpy_rad", series.euler_rpy_rad, euler[:m]),
                                        ("rates_rad_s", series.rates_rad_s, rates[:m])):
            np.copyto(buf, column_block)  # contiguous in a reused buffer (the writer would take a fresh one)
            file.write(name, buf)

    path.parent.mkdir(parents=True, exist_ok=True)
    kernel_s = 0.0
    with npz.NpzWriter(path, members) as file, ThreadPoolExecutor(max_workers=1) as writer:
        pending = deque([writer.submit(file.write, "t_s", recording.t_s)])
        for k, start in enumerate(range(0, n, rows)):
            stop = min(start + rows, n)
            if len(pending) >= CHUNK_BUFFERS:  # the writer is done with the buffer this chunk reuses
                pending.popleft().result()
            t0 = time.perf_counter()
            chunk_out = outputs[k % CHUNK_BUFFERS][:stop - start]
            series = built.batch_into(body.gyr_rad_s[start:stop], body.acc_m_s2[start:stop], body.mag[start:stop],
                                      body.dt_s[start:stop], chunk_out, euler=False)
            kernel_s += time.perf_counter() - t0
            pending.append(writer.submit(write_rows, chunk_out, series))
        while pending:
            pending.popleft().result()
        file.write("q_body_from_sensor", q_bs)
        file.write("info", info_text)
    log.info("replayed %s with %s: %d samples, the estimator %.3f s, in %d chunks written as they finished",
             recording.name, estimator, n, kernel_s, -(-n // rows))
    return kernel_s


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = (
        "INPUT: a BROAD trial (.npz/.hdf5/.mat), a PX4 log (.ulg), raw Xsens bytes (.bin), a CSV (columns in\n"
        "sitl/loaders/csvfile.py), 'scenario:NAME?k=v&...' (--list-scenarios) or 'default' (the bundled demo)."
    )
    parser.add_argument("input", nargs="?", help="the recording or scenario to replay")
    parser.add_argument("--estimator", default="acf", metavar="NAME",
                        help="acf (default), acf-plus (the daemon's default), acf-euler, pcf, tsekf, cf, accmag "
                             "or gyro")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="an estimator parameter (repeatable); --list-params shows them")
    parser.add_argument("--mounting", metavar="SPEC",
                        help="sensor-to-body rotation: z-up, identity, 'roll,pitch,yaw deg' or 'w,x,y,z' "
                             "(default: what the input's loader declares)")
    parser.add_argument("--output", "-o", type=Path, metavar="OUT.npz", help="where to write the attitude")
    parser.add_argument("--start-s", type=float, default=0.0, help="replay from this time (s)")
    parser.add_argument("--stop-s", type=float, default=float("inf"), help="replay up to this time (s)")
    parser.add_argument("--score", action="store_true",
                        help="score the attitude against the recording's reference (BROAD-style RMSE printed, "
                             "per-sample errors written)")
    parser.add_argument("--list-scenarios", action="store_true", help="list the scenarios and exit")
    parser.add_argument("--list-params", action="store_true", help="list the estimator's parameters and exit")


def is_replay_process() -> bool:
    """True when this process is the ``acf-bridge replay`` command itself, not a longer-lived process (a test,
    a notebook) calling ``bridge.cli.main``."""
    # acf-bridge [--log-level L] replay ...
    return Path(sys.argv[0]).name == "acf-bridge" and "replay" in sys.argv[1:4]


def exit_process_now() -> None:
    """End the ``acf-bridge replay`` process here, exit status 0, without the interpreter's teardown.

    Once the file is written and closed there is nothing left to do, but Python's teardown after numba (a
    thousand modules, LLVM's engine) took 0.3–0.4 s of wall time per run on this machine (``/usr/bin/time``
    against the time printed just before): a sixth of what the VQF script takes for the whole job. Logging's
    handlers and the standard streams are flushed first; atexit handlers do not run (numba writes its cache when it
    compiles, not at exit)."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def seconds_waited(t_run: float) -> float:
    """The wall time a user waited for this replay: from the process's start when the process is the
    ``acf-bridge replay`` command (its start-up and imports are part of the wait), else (``bridge.cli.main`` called
    in a longer-lived process: a test, a notebook) from ``run``'s start, ``t_run`` (``time.perf_counter()``)."""
    if is_replay_process():
        since_start = seconds_since_process_start()
        if since_start is not None:
            return since_start
    return time.perf_counter() - t_run


def seconds_since_process_start() -> float | None:
    """Wall time since this process started (Linux /proc; None elsewhere): what a user waits for."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start_s = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # starttime, field 22 of proc(5)
        return float(Path("/proc/uptime").read_text().split()[0]) - start_s
    except (OSError, ValueError, IndexError):
        return None


def run(args: argparse.Namespace) -> int:
    t_run = time.perf_counter()
    if args.list_scenarios:
        from sitl.sim.scenarios import list_scenarios

        for name, text in list_scenarios():
            print(f"{name:<20} {text}")
        return 0
    params = parse_params(args.param, args.estimator)
    if args.list_params:
        print(params_table(checked_estimator(args.estimator, params), args.estimator))
        return 0
    if not args.input:
        raise InputError("INPUT", "missing", "give a recording path, scenario:NAME, or default")
    if args.output is None:
        raise InputError("--output", "missing", "give --output OUT.npz: where to write the attitude")
    check_writable(args.output, "--output")
    check_input(args.input)  # a wrong path: said before anything loads
    mounting = None
    if args.mounting:
        from estimators.rotations import parse_mounting

        try:
            mounting = parse_mounting(args.mounting)
        except ValueError as exc:
            raise InputError(f"--mounting {args.mounting!r}", str(exc),
                             "write z-up, identity, 'roll,pitch,yaw deg' or 'w,x,y,z'") from None
    for flag, value in (("--start-s", args.start_s), ("--stop-s", args.stop_s)):
        if np.isnan(value) or (flag == "--start-s" and not np.isfinite(value)):
            raise InputError(f"{flag} {value}", "not a time", "give seconds from the recording's start, e.g. 10")
    if args.stop_s <= args.start_s:
        raise InputError(f"--start-s {args.start_s} --stop-s {args.stop_s}", "an empty stretch",
                         "give a --stop-s after --start-s")
    sliced = args.start_s > 0 or np.isfinite(args.stop_s)
    # The recording is read, and rotated into the body frame, in a thread while this one imports the estimator
    # (numba) and loads its kernel from the cache (numba's start-up: about a second of CPU, the largest part
    # of a replay's wait): file reads and numpy's loops release the GIL, and so do numba's LLVM calls for the
    # most part. Without --score the reference is not read at all. A bad estimator name or parameter is still
    # reported before the recording's own defects.
    import estimators  # noqa: F401  (the package, before the thread: its cache directory is chosen once)

    def load_in_body_frame():
        rec = load(args.input, reference=args.score)
        if sliced:
            rec = rec.slice(args.start_s, args.stop_s)
        return rec, body_samples(rec, mounting, in_place=True)  # rec is this run's alone

    with ThreadPoolExecutor(max_workers=1) as pool:
        loading = pool.submit(load_in_body_frame)
        est = checked_estimator(args.estimator, params)
        kernel = est.load_kernels(ahead_of_time=True)  # built by warm-up: no numba at all; else numba's
        recording, body = loading.result()
    if not recording.has_gyro:
        raise InputError(recording.meta.get("source", args.input), "no gyroscope sample is a number (all NaN or "
                         "infinite)", "the estimators integrate the gyro: give a recording that has one")
    if args.score:  # the errors need the whole attitude in memory
        result = replay(recording, args.estimator, params, mounting, built=est, score=True, body=body)
        write_npz(result, args.output)
        estimator_s, rmse_deg = result.seconds, result.rmse_deg
    else:  # the same file, written chunk by chunk beside the estimator
        estimator_s = replay_to_npz(recording, args.estimator, params, est, body, args.output)
        rmse_deg = None
    # The rate a user sees: samples over the wall time from the process's start (imports, load, estimator,
    # scoring, write), not the kernel's alone (given beside it).
    wall_s = seconds_waited(t_run)
    n = len(recording)
    print(f"{recording.name}: {n} samples, {recording.duration_s:.1f} s, estimator {args.estimator}: "
          f"{wall_s:.2f} s wall from start to written ({n / wall_s:,.0f} samples/s; the estimator alone "
          f"{estimator_s:.2f} s, {kernel} kernel) -> {args.output}")
    if rmse_deg is not None:
        r = rmse_deg
        where = "movement" if recording.movement is not None else "all samples"
        ref = recording.meta.get("reference") or "reference"
        if recording.has_mag:
            print(f"error against {ref} (RMSE over {r['n_samples']} samples, {where}): total "
                  f"{r['total_rmse_deg']:.2f}°, heading {r['heading_rmse_deg']:.2f}°, inclination "
                  f"{r['inclination_rmse_deg']:.2f}°")
        else:
            print(f"error against {ref} (RMSE over {r['n_samples']} samples, {where}): inclination (tilt) "
                  f"{r['inclination_rmse_deg']:.2f}°; heading not scored: the recording has no magnetometer data, "
                  "so heading is not observable (it drifts with the gyro)")
    elif recording.ref_quat_wxyz is None and not recording.meta.get("reference_not_loaded"):
        print("no reference in this recording: no error computed")
    else:
        print("the recording has a reference: add --score for the error against it")
    if is_replay_process():
        exit_process_now()
    return 0
