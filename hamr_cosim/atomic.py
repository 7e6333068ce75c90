"""Files that several processes may write at once (the plan cache, a sweep's table, an FMU build)
are replaced atomically: written to a temporary file of a unique name in the same folder, then
`os.replace`d over the target.  A reader sees the old file or the new one, never a half-written
one, and two writers of the same file cannot interleave (the last replace wins, whole)."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0o022)  # read once, at import (os.umask is process-wide; setting it back at once)
os.umask(_UMASK)


@contextmanager
def replacing(path: str | Path):
    """Yield a temporary path beside `path`; when the block ends without an error the temporary
    file replaces `path`, otherwise it is removed.  The file gets the mode a plain `open` would
    (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(name)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        os.close(fd)
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write `data` (str: UTF-8) to `path` atomically (see `replacing`)."""
    path = Path(path)
    with replacing(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return path
