"""The evaluation tools' input files, read or refused with ``InputError`` (one line: the input and the fix).

``estimators.design`` is pure math and raises ValueError on a model it cannot use; here, at the edge, a
file's absence, its format and its content become messages that name the flag and the file.
"""
from __future__ import annotations

import json

from bridge.errors import InputError, check_readable_file


def sensor_models(spec: str, flag: str = "--sensor-models"):
    """``estimators.design.load_sensor_models(spec)``: a preset name or a .toml/.json sensor-models file."""
    from estimators import design

    text = str(spec)
    if text not in design.PRESETS:
        if "." not in text.rsplit("/", 1)[-1] and "/" not in text:
            raise InputError(f"{flag} {text}", "neither a preset nor a file",
                             f"give a preset ({', '.join(design.PRESETS)}) or the path of a file written by "
                             "'acf-bridge identify'")
        check_readable_file(text, "sensor-models file")
    try:
        return design.load_sensor_models(text)
    except UnicodeDecodeError:
        raise InputError(f"{flag} {text}", "not a text file", "give a .toml or .json file written by "
                         "'acf-bridge identify'") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{flag} {text}", f"not valid JSON ({exc})", "fix the line it names") from None
    except (ValueError, KeyError, TypeError) as exc:
        if type(exc).__name__ == "TOMLDecodeError":
            raise InputError(f"{flag} {text}", f"not valid TOML ({exc})", "fix the line it names") from None
        raise InputError(f"{flag} {text}", f"not usable sensor models ({exc})",
                         "write the format documented in estimators/design.py, e.g. with 'acf-bridge identify'"
                         ) from None
