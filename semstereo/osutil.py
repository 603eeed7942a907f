"""Small operating-system helpers: the one atomic file writer of the project (text, JSON,
bytes and, through :func:`semstereo.checkpoint_io.atomic_save`, torch files) and the
lock-file owner check of the synthetic writer and the ablation runner."""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def _create_temp(path: Path) -> tuple[int, Path]:
    """A new, empty temporary file beside ``path``, opened for writing.

    The name holds the process id and a random part, so two processes (or two threads)
    writing the same target never share a temporary file; it starts with a dot so that no
    glob for the target's own pattern (``step_*.pt``, ``*.png``) picks up a half-written one.
    ``O_EXCL`` refuses an existing name; mode 0o666 lets the umask decide the permissions,
    as for a file written in place (``tempfile.mkstemp`` would make every report 0600).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:  # pragma: no cover - 32 random bits collided
            continue


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Write a file through ``write(f)`` so that a kill at any moment leaves either the
    previous file or the complete new one, never half of one.

    ``write`` gets a binary file object of a temporary file in the same folder (so the final
    rename stays on one file system); the data is flushed and fsync'ed, then
    ``os.replace`` puts it in place. If ``write`` (or anything after it) fails, the temporary
    file is removed and the target is left as it was. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Atomic write of ``data`` (an encoded image, a binary table, ...)."""
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomic write of ``text`` as UTF-8, newlines written as given (no translation)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_json(
    path: str | os.PathLike, data: Any, default: Callable[[Any], Any] | None = None
) -> Path:
    """Atomic JSON write, indented, with a final newline."""
    return atomic_write_text(path, json.dumps(data, indent=2, default=default) + "\n")


def process_alive(pid: int) -> bool:
    """Whether a process with this id exists (a lock file's owner, say). A process of another
    user counts as alive: signalling it is refused, but it is there."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def usable_cpus() -> int:
    """Logical CPUs this process may run on (its affinity mask on Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
