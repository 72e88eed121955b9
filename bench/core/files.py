"""Writing files so that a crash or a kill never leaves a half-written one, and canonical JSON.

Every writer of a recorded artefact (dataset meta, teacher caches, checkpoints, job records, the
results manifest, reports, figures, recordings) goes through `atomic_path`: the content is
written to a temporary file beside the target and renamed over it in one step, so a reader sees
either the old file or the new one. The renamed file gets the mode `open()` would have given it
(0644 under the usual umask 022), not the 0600 of `tempfile.mkstemp` nor whatever mode the writer
set (safetensors writes 0600): results and checkpoints are meant to be read by the colleagues
sharing a machine.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the OS allows (Linux's
    /proc/self/status); elsewhere set and restored under a lock, since `os.umask` can only be
    read by setting it."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def default_file_mode() -> int:
    """The permission bits `open(path, "w")` gives a new file: 0666 less the umask."""
    return 0o666 & ~current_umask()


@contextmanager
def atomic_path(path: str | Path, fsync: bool = False) -> Iterator[Path]:
    """Yields a temporary path beside `path` (hidden, ending in `.tmp`: writers that infer a
    format from the suffix must be told it); on a clean exit renames it over `path`, on an
    exception removes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    mode = default_file_mode()
    try:
        os.fchmod(fd, mode)  # mkstemp's 0600 would survive the rename
    finally:
        os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        # Again after the writer: some set the mode themselves (safetensors' save_file: 0600).
        os.chmod(tmp, mode)
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], Any], fsync: bool = False) -> Path:
    """Calls `write(binary file)` on a temporary file, then renames it over `path`."""
    with atomic_path(path, fsync=fsync) as tmp, open(tmp, "wb") as f:
        write(f)
    return Path(path)


def atomic_write_text(path: str | Path, text: str, fsync: bool = False) -> Path:
    """Writes `text` (UTF-8) to `path` atomically."""
    return atomic_write(path, lambda f: f.write(text.encode()), fsync=fsync)


def atomic_write_json(path: str | Path, data: Any, fsync: bool = False, **dumps: Any) -> Path:
    """Writes `json.dumps(data, **dumps)` and a newline to `path` atomically."""
    return atomic_write_text(path, json.dumps(data, **dumps) + "\n", fsync=fsync)


def canonical_json(
    data: Any, default: Callable[[Any], Any] | None = None, allow_nan: bool = True
) -> str:
    """JSON with sorted keys and no whitespace: equal data give equal text (and equal hashes)."""
    return json.dumps(
        data, sort_keys=True, separators=(",", ":"), default=default, allow_nan=allow_nan
    )
