"""Writing files safely: every file the project writes goes through ``atomic_write``.

A file is written to a temporary file beside its target and renamed over it only when complete, so an
interrupted write (a kill, a full disk, an exception) leaves the old file, or nothing, never a partial
file that looks complete. ``check_output_path`` finds a bad output path before any work starts, and
an operating-system error while writing (no space, no permission, a read-only disk) is a ValueError
naming the argument and the path, like every other user error.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_path", "check_output_path", "write_text"]


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def check_output_path(path, name: str = "out", *, suffix: str | None = None) -> Path:
    """``path`` as a ``Path`` after checking that a file can be written there: it is not a folder, its
    folder exists, and a file can be created in it (tried: a temporary file is created and removed, which
    also catches read-only disks and places where even root may not write); with ``suffix`` (e.g.
    ".npz") it must end with it (nothing is appended silently). Raises ValueError naming ``name`` and
    what to do."""
    if path is None or str(path) == "":
        raise ValueError(f"{name}: expected a file path, got {path!r}")
    p = Path(os.fspath(path))
    if p.is_dir():
        raise ValueError(f"{name}: {str(p)!r} is a folder; give a file path")
    if suffix is not None and p.suffix != suffix:
        raise ValueError(f"{name}: expected a file name ending in {suffix}, got {str(p)!r}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist; create it first"
        raise ValueError(f"{name}: the folder {str(folder)!r} {what}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{name}: the folder {str(folder)!r} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{name}: {str(p)!r} exists and is not writable")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise ValueError(f"{name}: cannot write in the folder {str(folder)!r} ({_reason(exc)})") from None
    os.close(fd)
    os.unlink(probe)
    return p


def _mode_for(p: Path) -> int:
    """The mode a new file at ``p`` gets: the replaced file's, else 0666 minus the umask (as ``open`` does)."""
    try:
        return p.stat().st_mode & 0o7777
    except FileNotFoundError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", *, name: str = "out", encoding: str | None = None):
    """Open a temporary file beside ``path`` for writing (``mode`` "wb" or "w"); on a normal exit it is
    flushed to disk and renamed to ``path`` (replacing any old file), on an exception it is removed and
    ``path`` is left as it was. An OSError while writing becomes a ValueError naming ``name``."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode: expected 'w' or 'wb', got {mode!r}")
    p = check_output_path(path, name)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent if str(p.parent) else ".")
    except OSError as exc:
        raise ValueError(f"{name}: cannot write {str(p)!r} ({_reason(exc)})") from None
    try:
        with os.fdopen(fd, mode, encoding=encoding if mode == "w" else None) as f:
            os.fchmod(f.fileno(), _mode_for(p))   # mkstemp makes the file private (0600); a written file gets the usual mode
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ValueError(f"{name}: writing {str(p)!r} failed ({_reason(exc)}); the old file, if any, is unchanged") from None
        raise


def write_text(path, text: str, *, name: str = "out") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_write(path, "w", name=name, encoding="utf-8") as f:
        f.write(text)
    return Path(os.fspath(path))


def atomic_write_path(path, write, *, name: str = "out") -> Path:
    """Run ``write(tmp)`` for a writer that takes a path (Open3D's mesh writers), with ``tmp`` named like
    ``path`` in a fresh folder beside it, then move every file it made (e.g. an OBJ's ``.mtl``) next to
    ``path`` by renaming, one file at a time; on an exception nothing is moved."""
    p = check_output_path(path, name)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        tmpdir = Path(tempfile.mkdtemp(prefix=f".{p.name}.", dir=parent))
    except OSError as exc:
        raise ValueError(f"{name}: cannot write in {str(parent)!r} ({_reason(exc)})") from None
    try:
        write(tmpdir / p.name)
        for f in sorted(tmpdir.iterdir()):
            os.replace(f, parent / f.name)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return p
