"""``acf-bridge identify``: fit chapter 3's sensor models from a sine-sweep recording with a reference.

    acf-bridge identify INPUT [--reference recording|ENCODER.csv] [--axis roll|pitch|yaw] [--freqs-hz LIST]
                        [--out sensor-models.toml] [--base FILE] [--plot DIR] [--json OUT]

INPUT is any recording ``sitl.loaders.load`` reads (.bin, .csv, .npz, ``scenario:...``). The reference is the
recording's own reference orientation (``recording``, the default) or a rotary-table encoder log
``t_s,angle_deg`` on the recording's clock. A stepped-sine recording of one's own is fitted per frequency when
``--freqs-hz`` names its steps (a ``scenario:sweep`` by its own schedule); anything else as a chirp. The written
file is the sensor-models format of ``estimators.design``: pass it to ``acf-bridge design --sensor-models FILE``
and to the daemon.
"""
from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from sitl.argtypes import fraction, positive_s
from sitl.jsonfile import write_json

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="INPUT", help="the sweep recording (a path or scenario:NAME?k=v)")
    parser.add_argument("--reference", default="recording", metavar="recording|CSV",
                        help="the true angle: the recording's reference orientation (default) or an encoder log "
                        "CSV with columns t_s,angle_deg")
    parser.add_argument("--axis", choices=("roll", "pitch", "yaw"),
                        help="the swept axis (default: the reference's most moving axis)")
    parser.add_argument("--out", type=Path, default=Path("sensor-models.toml"), metavar="FILE",
                        help="the sensor-models file to write (.toml or .json; default sensor-models.toml)")
    parser.add_argument("--base", metavar="FILE",
                        help="start from these sensor models (a file or preset) and replace only the identified paths")
    parser.add_argument("--freqs-hz", metavar="LIST",
                        help="the frequencies of a stepped-sine recording, comma-separated (e.g. 0.1,0.2,0.5,1,2): "
                        "each is fitted by a sine over its own segment's whole cycles, so every step is seen; "
                        "without it a recording is read as a chirp (Welch), a scenario:sweep by its own schedule")
    parser.add_argument("--segment-s", type=positive_s, default=20.0,
                        help="Welch segment length, s (longer resolves lower frequencies; default 20)")
    parser.add_argument("--min-coherence", type=fraction, default=0.9,
                        help="use only frequencies with at least this coherence (default 0.9)")
    parser.add_argument("--min-power", type=fraction, default=1e-3,
                        help="use only frequencies where the reference's power is at least this fraction of its peak "
                        "(default 1e-3; lower it for stepped sines whose high-frequency steps are short)")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write measured-vs-fit Bode plots here")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the measured responses and fits as JSON")


def parse_freqs(text: str) -> tuple[float, ...]:
    """``--freqs-hz 0.1,0.2,...``: positive, finite frequencies in Hz."""
    from bridge.errors import InputError

    try:
        freqs = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        freqs = ()
    if not freqs or not all(math.isfinite(f) and f > 0 for f in freqs):
        raise InputError(f"--freqs-hz {text}", "not a list of frequencies",
                         "give the stepped sine's frequencies in Hz, comma-separated, e.g. --freqs-hz 0.1,0.5,1,2")
    return freqs


def run(args: argparse.Namespace) -> int:
    from bridge.errors import InputError, check_readable_file, check_writable
    from estimators import design
    from sitl.evaluation import identify, inputs
    from sitl.loaders import load

    check_writable(args.out, "--out")  # before the work: a typo in an output path loses nothing
    if args.json:
        check_writable(args.json, "--json")
    if args.plot:
        check_writable(args.plot, "--plot", folder=True)
    recording = load(args.input)
    reference = None
    if args.reference != "recording":
        if args.axis is None:
            raise InputError("--reference CSV", "gives one angle", "say which with --axis roll|pitch|yaw")
        check_readable_file(args.reference, "encoder log")
    base = inputs.sensor_models(args.base, "--base") if args.base else None
    if args.reference != "recording":
        try:
            reference = identify.read_reference_csv(Path(args.reference), recording.t_s)
        except ValueError as exc:  # genfromtxt's refusals (and a binary file's UnicodeDecodeError)
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(f"--reference {args.reference}", f"not an encoder log ({detail})",
                             "write a CSV with the header t_s,angle_deg on the recording's clock") from exc
    freqs_hz = parse_freqs(args.freqs_hz) if args.freqs_hz else None
    try:  # identify's ValueErrors are its verdicts on the input (no reference, too short, no coherence)
        results = identify.identify(recording, axis=args.axis, reference_rad=reference,
                                    segment_s=args.segment_s, min_coherence=args.min_coherence,
                                    min_power=args.min_power, freqs_hz=freqs_hz)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    models = identify.sensor_models(results, base=base, name=Path(args.out).stem)
    design.Design(models=models)  # the design must accept what we write (DC gains, stable compensators)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    design.save_sensor_models(models, args.out)
    print(identify.format_results(results))
    print(f"wrote {args.out}: use it with 'acf-bridge design --sensor-models {args.out}'")
    doc = identify.as_json(results)
    if args.json:
        write_json(args.json, doc)
    if args.plot:
        from sitl.evaluation import report

        for path in report.identify_plot(doc, args.plot):
            log.info("wrote %s", path)
    return 0
