"""``acf-bridge sitl``: the whole chain (emulated MTi → the real daemon → MAVLink) on a recording or in closed loop.

    acf-bridge sitl default                      the bundled BROAD excerpt, the README's demo
    acf-bridge sitl PATH|scenario:NAME [--speed X] [--json OUT] [--report DIR]
    acf-bridge sitl --closed-loop [--short]      fly 20° steps and gusts on the daemon's attitude
    acf-bridge sitl --closed-loop INPUT          fly INPUT's reference attitude (e.g. scenario:steps) as setpoint

The ``--inject-*`` options break the chain on purpose, through the real processes, so that a test (or a
sceptical reader) can see the verdict turn to FAIL: a wrong mounting handed to the daemon (a frame mix-up),
a sign error in the sensor data the emulated MTi sends (``--inject-sign gyr_y``: a miswired or misconfigured
sensor axis), a stall of the emulated device, dropped or corrupted frames, the port vanishing, the daemon
stopped mid-run.
"""
from __future__ import annotations

import argparse
import logging
import sys

from bridge.errors import InputError, check_writable
from sitl.argtypes import nonnegative_s, positive, probability, time_window

log = logging.getLogger(__name__)


def _axes(text: str) -> tuple[str, ...]:
    from sitl.emulator.faults import parse_axis

    axes = tuple(a.strip() for a in text.split(",") if a.strip())
    try:
        for a in axes:
            parse_axis(a)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    if not axes:
        raise argparse.ArgumentTypeError("expected at least one SENSOR_AXIS, e.g. gyr_y")
    return axes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", default=None,
                        help="'default' (the bundled BROAD excerpt), a recording path (.npz .hdf5 .mat .ulg .bin .csv) "
                             "or scenario:NAME[?k=v]; with --closed-loop optional: the vehicle then flies INPUT's "
                             "reference attitude as its setpoint (INPUT must have one), without INPUT the default "
                             "plan of 20° steps and gusts")
    parser.add_argument("--speed", type=positive, default=None,
                        help="recording (or simulated) seconds per wall-clock second (replay default 2, closed loop 1)")
    parser.add_argument("--closed-loop", action="store_true", help="fly a simulated vehicle on the daemon's attitude")
    parser.add_argument("--short", action="store_true", help="closed loop: one roll step and one gust (CI)")
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON to OUT")
    parser.add_argument("--report", metavar="DIR", help="write PNG plots to DIR")
    parser.add_argument("--rate", type=positive, default=None, metavar="HZ",
                        help="the daemon's ATTITUDE rate (replay default 50, closed loop 100)")
    parser.add_argument("--duration", type=positive, default=None, metavar="S",
                        help="replay (or, closed loop, fly) only the first S seconds of the recording")
    parser.add_argument("--warmup", type=nonnegative_s, default=2.0, metavar="S",
                        help="seconds of recording time left out of the attitude error (estimator start-up)")
    faults = parser.add_argument_group("fault injection (through the real chain)")
    faults.add_argument("--inject-mounting", metavar="SPEC",
                        help="give the daemon this mounting instead of the recording's (a frame mix-up), e.g. identity")
    faults.add_argument("--inject-sign", type=_axes, metavar="SENSOR_AXIS[,...]",
                        help="the emulated MTi sends this axis of this sensor negated in every frame (a sign "
                             "error of the sensor data): gyr_x gyr_y gyr_z acc_x acc_y acc_z mag_x mag_y mag_z")
    faults.add_argument("--inject-stall", type=time_window, metavar="AT_S:FOR_S",
                        help="the emulated MTi stops sending at AT_S (recording time) for FOR_S seconds")
    faults.add_argument("--inject-vanish", type=time_window, metavar="AT_S:FOR_S",
                        help="the emulated MTi's port disappears at AT_S for FOR_S seconds")
    faults.add_argument("--inject-drop", type=probability, metavar="P", help="drop each frame with probability P")
    faults.add_argument("--inject-corrupt", type=probability, metavar="P", help="corrupt each frame with probability P")
    faults.add_argument("--stop-daemon-at", type=nonnegative_s, metavar="S",
                        help="stop the daemon at S seconds (recording or simulated time)")


def run(args: argparse.Namespace) -> int:
    from sitl.harness import runner

    try:
        return _run(args)
    except runner.HarnessError as exc:
        print(f"acf-bridge sitl: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from sitl.harness import report, runner

    if args.json:
        check_writable(args.json, "--json")
    if args.report:
        check_writable(args.report, "--report", folder=True)
        from sitl.extras import require

        require("matplotlib")  # the plots come after the whole run: a missing extra is said before it

    if args.closed_loop:
        from sitl.harness.closed_loop import ClosedLoopConfig, TrajectoryError, reference_trajectory

        config = ClosedLoopConfig(
            speed=args.speed or 1.0, output_rate_hz=args.rate or 100.0, short=args.short,
            stop_daemon_at_s=args.stop_daemon_at,
        )
        trajectory = None
        if args.input:
            from sitl.loaders import load

            if args.short:
                raise InputError("--short", "is the default plan's", "with an INPUT use --duration S")
            try:
                trajectory = reference_trajectory(load(args.input), config.imu_rate_hz, args.duration)
            except TrajectoryError as exc:
                raise InputError(str(exc)) from exc
        result = runner.run_closed_loop(config, trajectory=trajectory, **runner.injections_from_args(args))
        print(report.closed_loop_table(result, config))
        if args.json:
            report.write_json(args.json, result.to_json())
        if args.report:
            for path in report.closed_loop_plots(args.report, result):
                log.info("wrote %s", path)
        return 0 if result.passed else 1

    if not args.input:
        raise InputError("INPUT", "missing", "give a recording ('default' for the bundled one) or --closed-loop")
    from sitl.loaders import load

    recording = load(args.input)
    if args.duration:
        recording = recording.slice(0.0, args.duration)
    speed = args.speed or 2.0
    rate = args.rate or 50.0
    result = runner.run_replay(recording, speed=speed, rate_hz=rate, warmup_s=args.warmup,
                               **runner.injections_from_args(args))
    print(report.replay_table(recording.name, result, speed=speed, rate_hz=rate, samples=len(recording)))
    if args.json:
        report.write_json(args.json, {"input": args.input, "samples": len(recording), **result.to_json()})
    if args.report:
        for path in report.replay_plots(args.report, recording.name, result):
            log.info("wrote %s", path)
    return 0 if result.passed else 1
