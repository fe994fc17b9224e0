"""What the emulated MTi can do wrong, on purpose: the ``Faults`` to inject while measuring, the queue of
faults requested at run time (``Emulator.drop()``, ``corrupt()``, ``stall()``, ``vanish()``, ``restart()``),
and ``FaultBehaviour``, the emulator's part that applies them. The one ``Faults`` of the project: the SITL
harness is to pass it through."""
from __future__ import annotations

import random
import threading
import time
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


class FaultBehaviour:
    """The ``Emulator``'s part that applies the faults: to each frame on its way out, at their scheduled
    recording times, and the vanishing port; it uses the emulator's ``_write``, ``_event`` and state."""

    def _emit(self, frame: bytes, sample: int | None) -> None:
        """Apply the faults to one frame and write it; log it when it went out intact or not."""
        self._counter += 1
        if self._stall_until_s is not None:
            return
        take = self._manual.take_one
        if take("drop") or (self.faults.drop_prob and self._rng.random() < self.faults.drop_prob):
            self._event("dropped", sample=sample)
            return
        if take("corrupt") or (self.faults.corrupt_prob and self._rng.random() < self.faults.corrupt_prob):
            frame = corrupt_bytes(frame, self._rng)
            self._event("corrupted", sample=sample)
        if self._write(frame) and sample is not None:
            with self._lock:
                self._log_index.append(sample)
                self._log_t.append(time.monotonic())

    def _vanish_now(self, seconds: float) -> None:
        self._event("vanished", seconds=seconds)
        self.mode = "vanished"
        self.measuring.clear()
        self._line.close(unlink=True)
        if self._stop.wait(seconds):
            return
        self._open_pty()
        self._event("reappeared")
        self._power_up()

    def _check_scheduled_faults(self, t_s: float) -> None:
        f = self.faults
        if f.stall_at_s is not None and not self._stall_done and t_s >= f.stall_at_s:
            self._stall_done = True
            self._manual.request("stall", f.stall_s)
        if f.vanish_at_s is not None and not self._vanish_done and t_s >= f.vanish_at_s:
            self._vanish_done = True
            self._vanish_now(f.vanish_s)
