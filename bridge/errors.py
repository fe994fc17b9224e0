"""The one kind of error a command turns into a message and exit status 2: an input it cannot use.

An input is whatever a user hands a command: a file, a folder, a port, a flag's value. ``InputError`` names
the input, what is wrong with it and the fix; ``bridge.cli`` prints it as one line and exits 2. Anything
else that escapes a command is a bug and keeps its traceback.

The operating system's refusals to open a path (missing, a folder where a file belongs, no permission) are
input errors too: ``from_os_error`` words them with their fix.
"""
from __future__ import annotations

import errno
import os


class InputError(ValueError):
    """``input``: ``problem``; ``fix``. With one argument, the message is the whole text (it already names the
    input and the fix): the form the loaders' ``RecordingError`` has always used."""

    def __init__(self, input: object, problem: str | None = None, fix: str | None = None):
        self.input = str(input)
        self.problem = problem
        self.fix = fix
        if problem is None:
            text = self.input
        else:
            text = f"{self.input}: {problem}" + (f"; {fix}" if fix else "")
        super().__init__(text)


_FIXES = {
    errno.ENOENT: "no such file or folder; check the path (relative paths start at {cwd})",
    errno.EACCES: "permission denied; make it readable (chmod u+r) or run as a user who may read it",
    errno.EPERM: "operation not permitted; check the path's owner and permissions",
    errno.EISDIR: "is a folder; give a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder; check the path",
    errno.ENOSPC: "no space left on the device; free some or write elsewhere",
    errno.EROFS: "read-only file system; write elsewhere",
}


def from_os_error(exc: OSError) -> InputError:
    """The OS's refusal of a path as an InputError naming the path and the fix."""
    where = exc.filename if exc.filename is not None else "input"
    text = _FIXES.get(exc.errno or -1)
    if text is None:
        return InputError(where, exc.strerror or str(exc), "check the path and that the device or file is usable")
    problem, _, fix = text.partition("; ")
    return InputError(where, problem, fix.format(cwd=os.getcwd()))


def check_readable_file(path: os.PathLike | str, what: str = "file") -> None:
    """Raise InputError unless ``path`` is an existing, readable, non-empty regular file."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise InputError(p, "no such file", f"check the path of the {what} (relative paths start at {os.getcwd()})")
    if os.path.isdir(p):
        raise InputError(p, f"is a folder, not a {what}", f"give the {what} inside it")
    if not os.access(p, os.R_OK):
        raise InputError(p, "permission denied", "make it readable (chmod u+r) or run as a user who may read it")
    if os.path.isfile(p) and os.path.getsize(p) == 0:
        raise InputError(p, f"the {what} is empty (0 bytes)", "give a complete file; was it written to the end?")


def check_writable(path: os.PathLike | str, flag: str, *, folder: bool = False) -> None:
    """Raise InputError unless ``path`` (an output file, or a folder with ``folder=True``) can be written:
    checked before the work, so that a long run's result is not lost to a typo in its output path."""
    p = os.path.abspath(os.fspath(path))
    if os.path.exists(p):
        if folder and not os.path.isdir(p):
            raise InputError(f"{flag} {path}", "is a file, not a folder", "give a folder (it is created if absent)")
        if not folder and os.path.isdir(p):
            raise InputError(f"{flag} {path}", "is a folder", "give a file path inside it")
        if not os.access(p, os.W_OK):
            raise InputError(f"{flag} {path}", "is not writable", "give a path you may write (e.g. under /tmp)")
        return
    parent = os.path.dirname(p)
    while parent and not os.path.exists(parent):  # folders to be created: the first existing one decides
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise InputError(f"{flag} {path}", f"{parent} is a file, not a folder", "check the path")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{flag} {path}", f"the folder {parent} is not writable",
                         "give a path you may write (e.g. under /tmp)")
