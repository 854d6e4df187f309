"""Files the project writes: one atomic write, one checksum.

- :func:`atomic_path` / :func:`atomic_write_bytes` / :func:`atomic_write_text`: every file the
  project writes (run folders, reports, exported policies, plots, logs) goes through these, so a
  reader never sees a half-written file;
- :func:`sha256_file`: the checksum recorded for a file;
- :func:`slug`: a file-name-safe form of a name (a profile's, in the names of exported
  schedules and drive logs).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "sha256_file", "slug"]


def slug(name: str) -> str:
    """A file-name-safe form of a profile name ("heldout_03", "gen_42")."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "profile"


def _default_mode() -> int:
    """Permissions a plain ``open(path, "w")`` would give (0o666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path` to write to; on success it is fsynced and renamed
    to `path`, on an exception removed (the old file, or none, stays).

    The temporary name keeps `path`'s suffix, so savers that append one when it is missing
    (``np.savez``, SB3's ``model.save``, matplotlib's ``savefig``) write exactly there::

        with atomic_path(run / "model.zip") as tmp:
            model.save(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        # mkstemp creates 0600; keep an existing file's mode, else what open() would give
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else _default_mode())
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
