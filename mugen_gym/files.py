"""Files written whole or not at all: every checkpoint, plot and exported policy of the project.

`atomic_path` hands out a temporary file in the target's folder (``.tmp_*``); when the block
ends without an error the file is flushed to disk, given the usual mode (0666 & ~umask, not
mkstemp's 0600) and renamed over the target in one step (``os.replace``), so a crash or a kill
leaves the previous file or none, never a truncated one. `clean_stale_temps` removes the
``.tmp_*`` files a killed run left behind.
"""

from __future__ import annotations

import contextlib
import glob
import os
import tempfile
import time
from collections.abc import Iterator

TEMP_PREFIX = ".tmp_"


def default_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give: 0666 & ~umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """A temporary path to write; renamed to `path` when the block succeeds (module docstring)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=TEMP_PREFIX, suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, default_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def clean_stale_temps(folder: str, older_than_s: float = 60.0) -> list[str]:
    """Remove ``.tmp_*`` files in `folder` older than `older_than_s` (left by a killed run)."""
    removed = []
    now = time.time()
    for path in glob.glob(os.path.join(folder, TEMP_PREFIX + "*")):
        try:
            if now - os.path.getmtime(path) > older_than_s:
                os.unlink(path)
                removed.append(path)
        except OSError:
            pass
    return removed
