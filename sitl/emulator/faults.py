"""What the emulated MTi can do wrong, on purpose: the ``Faults`` to inject while measuring, and the
queue of faults requested at run time (``Emulator.drop()``, ``corrupt()``, ``stall()``, ``vanish()``,
``restart()``). The one ``Faults`` of the project: the SITL harness passes it through."""
from __future__ import annotations

import random
import threading
from collections import deque
from dataclasses import dataclass

SIGN_SENSORS = ("gyr", "acc", "mag")


def parse_axis(text: str) -> tuple[str, int]:
    """``"gyr_y"`` -> ``("gyr", 1)``; a ValueError names what is accepted."""
    sensor, _, axis = text.strip().lower().partition("_")
    if sensor not in SIGN_SENSORS or axis not in ("x", "y", "z"):
        raise ValueError(f"{text!r}: expected SENSOR_AXIS with SENSOR one of gyr, acc, mag and AXIS one of "
                         "x, y, z (e.g. gyr_y)")
    return sensor, "xyz".index(axis)


@dataclass
class Faults:
    """Faults to inject while measuring. Probabilities are per frame; ``*_at_s`` are positions in the
    recording (its time from the start, s), durations are wall-clock seconds."""

    drop_prob: float = 0.0  # frames not written (the counter still advances: the driver sees a gap)
    corrupt_prob: float = 0.0  # frames with a few bytes flipped
    stall_at_s: float | None = None  # the stream stops for stall_s (frames lost, counter advances)
    stall_s: float = 0.0
    vanish_at_s: float | None = None  # the port disappears for vanish_s, then the device powers up again
    vanish_s: float = 0.0
    flip_axes: tuple = ()  # e.g. ("gyr_y",): that axis of that sensor (gyr, acc, mag; x, y, z) negated
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.flip_axes, str):
            object.__setattr__(self, "flip_axes", tuple(a for a in self.flip_axes.split(",") if a))
        for axis in self.flip_axes:
            parse_axis(axis)

    def signs(self) -> dict[str, list[float]]:
        """Per sensor, the sign of each axis as sent (−1 where ``flip_axes`` names it)."""
        signs = {name: [1.0, 1.0, 1.0] for name in SIGN_SENSORS}
        for axis in self.flip_axes:
            sensor, k = parse_axis(axis)
            signs[sensor][k] = -1.0
        return signs


def corrupt_bytes(frame: bytes, rng: random.Random) -> bytes:
    """The frame with one to three bytes flipped at random places."""
    f = bytearray(frame)
    for _ in range(rng.randint(1, 3)):
        f[rng.randrange(len(f))] ^= rng.randint(1, 255)
    return bytes(f)


class FaultQueue:
    """Faults requested at run time, thread-safe: counted ones (drop, corrupt, restart: the next n frames
    or once) and timed ones (stall, vanish: seconds)."""

    def __init__(self):
        self._items: deque = deque()
        self._lock = threading.Lock()

    def request(self, kind: str, value: float) -> None:
        with self._lock:
            self._items.append((kind, value))

    def take_one(self, kind: str) -> bool:
        """Consume one count of a pending fault of this kind."""
        with self._lock:
            for i, (k, v) in enumerate(self._items):
                if k == kind:
                    if v <= 1:
                        del self._items[i]
                    else:
                        self._items[i] = (k, v - 1)
                    return True
        return False

    def take_whole(self, kind: str) -> float | None:
        """Remove a pending timed fault of this kind and return its duration."""
        with self._lock:
            for i, (k, v) in enumerate(self._items):
                if k == kind:
                    del self._items[i]
                    return v
        return None
