"""Files: written so that a crash or a kill never leaves a half-written one behind, and
the folder the command line caches in. Standard library only, so the CLI reads it before
anything heavy loads."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path` (same folder, same suffix) to write to; on
    success it is renamed over `path` in one step, on an exception it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp" + path.suffix)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; the result is an ordinary file
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, save) -> None:
    """Call `save(file)` on a binary file object, then put the result at `path` atomically."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        save(f)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write(path, lambda f: f.write(text.encode()))


def default_cache_dir() -> Path:
    """$FMAPJAX_CACHE, else ~/.cache/fmapjax: where the command line caches. Library calls
    cache only where they are given a `cache_dir`."""
    return Path(os.environ.get("FMAPJAX_CACHE", Path.home() / ".cache" / "fmapjax"))
