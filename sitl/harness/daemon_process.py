"""The real daemon, started as systemd would start it: its own process, its command line, its stderr to a log.

``DaemonProcess`` runs ``acf-bridge run --device LINK --mavlink udpout:127.0.0.1:PORT --rate HZ --mounting M``
with a throw-away parameter state file (so that a run never reads or writes the user's), stops it with
SIGTERM (SIGKILL after a grace period) and keeps its log for the report. ``stop(hard=True)`` kills it at once,
the way a crash would.
"""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)


def _command() -> list[str]:
    script = Path(sys.executable).with_name("acf-bridge")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "bridge.cli"]


class DaemonProcess:
    def __init__(self, workdir: Path, device: str, mavlink_url: str, rate_hz: float, mounting: str,
                 extra_args: list[str] | None = None):
        self.workdir = Path(workdir)
        self.log_path = self.workdir / "daemon.log"
        self.args = [
            *_command(), "--log-level", "INFO", "run",
            "--device", device, "--mavlink", mavlink_url, "--rate", f"{rate_hz:g}", "--mounting", mounting,
            "--state-file", str(self.workdir / "params.json"), *(extra_args or []),
        ]
        self.proc: subprocess.Popen | None = None
        self.stopped_at: float | None = None

    def start(self) -> "DaemonProcess":
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)  # never talk to the real systemd from a test
        env.pop("JOURNAL_STREAM", None)
        self._log_file = open(self.log_path, "wb")
        log.info("starting the daemon: %s", " ".join(self.args))
        self.proc = subprocess.Popen(self.args, stdout=self._log_file, stderr=subprocess.STDOUT, env=env,
                                     cwd=self.workdir, start_new_session=True)
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, hard: bool = False, grace_s: float = 3.0) -> int | None:
        """Stop it (SIGTERM, or SIGKILL when ``hard``); returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.stopped_at = time.monotonic()
            self.proc.send_signal(signal.SIGKILL if hard else signal.SIGTERM)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                log.warning("the daemon ignored SIGTERM for %.0f s: killing it", grace_s)
                self.proc.kill()
                self.proc.wait(timeout=grace_s)
        self._log_file.close()
        return self.proc.returncode

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = 15) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])
