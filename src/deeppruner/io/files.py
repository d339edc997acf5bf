"""Files on disk: atomic writes, output-path checks before long work, whole-file reads.

Every writer of the package goes through :func:`atomic_write`; every failure here is a one-line
:class:`~deeppruner.errors.DeepPrunerInputError` naming the path.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Union

from ..errors import DeepPrunerInputError

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["atomic_write", "check_output_dir", "check_output_file", "read_bytes", "read_text"]


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: PathLike, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` only on success.

    The result gets permission bits ``mode``, by default those a plain ``open()`` gives
    (0666 less the umask, usually 0644); checkpoints pass 0o600.  The temporary name keeps
    the file's suffix so format detection by extension still works.  On any exception the
    temporary file is removed; an ``OSError`` (disk full, read-only or missing folder,
    permission) becomes a one-line :class:`DeepPrunerInputError` naming ``path``, other
    exceptions propagate unchanged.
    """
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=f".tmp{final.suffix}",
                                        dir=folder)
    except OSError as exc:
        raise DeepPrunerInputError(f"{final}: cannot write ({_reason(exc)})") from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_current_umask() if mode is None else mode)
        os.replace(tmp, final)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise DeepPrunerInputError(f"{final}: cannot write ({_reason(exc)})") from None
        raise


def _reason(exc: BaseException) -> str:
    """A short reason: an OS error's text ("No space left on device"), else the first line."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _probe_writable(folder: Path, what: str) -> None:
    """Create and remove a temporary file in ``folder``; failure is a one-line error."""
    try:
        fd, name = tempfile.mkstemp(prefix=".deeppruner-write-test.", dir=folder)
    except OSError as exc:
        raise DeepPrunerInputError(f"{folder}: {what} folder is not writable ({_reason(exc)})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)


def check_output_dir(path: PathLike, what: str = "output") -> Path:
    """Check, before any long work, that ``path`` is or can become a writable folder.

    A file at ``path`` (or at a folder above it), or a folder that cannot be written, is a
    one-line :class:`DeepPrunerInputError`.  Nothing is created.  Returns ``path``.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise DeepPrunerInputError(f"{folder}: {what} folder is an existing file")
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise DeepPrunerInputError(f"{folder}: cannot create the {what} folder: {existing} is a file")
    _probe_writable(existing if str(existing) else Path("."), what)
    return folder


def check_output_file(path: PathLike, what: str = "output") -> Path:
    """Check, before any long work, that the file ``path`` can be written.

    Its folder must exist and be writable, and ``path`` must not be a folder; otherwise a
    one-line :class:`DeepPrunerInputError`.  Returns ``path``.
    """
    final = Path(path)
    if final.is_dir() or str(path).endswith(("/", os.sep)):
        raise DeepPrunerInputError(f"{path}: {what} must be a file name, not a folder")
    folder = final.parent if str(final.parent) else Path(".")
    if not folder.exists():
        raise DeepPrunerInputError(f"{final}: cannot write {what}: folder {folder} does not exist")
    if not folder.is_dir():
        raise DeepPrunerInputError(f"{final}: cannot write {what}: {folder} is not a folder")
    _probe_writable(folder, what)
    return final


def read_bytes(path: PathLike, what: str) -> bytes:
    """Whole file contents; a missing or unreadable file is a one-line error naming ``what``."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise DeepPrunerInputError(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise DeepPrunerInputError(f"{path}: is a folder, expected a {what} file") from None
    except OSError as exc:
        raise DeepPrunerInputError(f"{path}: cannot read {what} file ({exc.strerror})") from None


def read_text(path: PathLike, what: str) -> str:
    """A text file's contents (UTF-8, undecodable bytes replaced), errors as :func:`read_bytes`."""
    return read_bytes(path, what).decode("utf-8", errors="replace")
