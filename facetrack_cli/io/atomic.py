"""Write outputs atomically: a temporary file beside the target, renamed into place.

An interrupted or failed run never leaves a half-written file under the final name. A
temporary file's name says whose it is, ``.<stem>.<host>-<pid>-<random>.part<ext>``
(``host`` a hash of the host name): a run killed before its clean-up leaves its temporaries,
and the next writer of the same target on that host removes those whose process has ended.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import tempfile
import zlib
from collections.abc import Iterator
from pathlib import Path

from facetrack_cli.errors import FacetrackError


def check_target(target: str | os.PathLike[str], suffixes: tuple[str, ...] = ()) -> None:
    """Refuse, before any work is done, an output whose folder is missing or not
    writable, or whose extension is not one of ``suffixes`` (when given)."""
    target = Path(target)
    if suffixes and target.suffix.lower() not in suffixes:
        raise FacetrackError(f"{target}: expected a {' or '.join(suffixes)} file name")
    _check_parent(target)


def _check_parent(target: Path) -> None:
    parent = target.parent
    if not parent.is_dir():
        raise FacetrackError(f"{target}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise FacetrackError(f"{target}: directory {parent} is not writable")


def _named_as_target(error: BaseException, tmp: Path, target: Path) -> BaseException:
    """``error`` as the user should see it: about ``target``, never its temporary name.

    A FacetrackError's message has the temporary path replaced by the target's (so a file in
    a temporary folder is named as it will be in the target folder); an OSError, which in
    the block can only come from writing, becomes a one-line FacetrackError naming the target.
    Anything else is returned as it is.
    """
    if isinstance(error, FacetrackError):
        error.args = (str(error).replace(str(tmp), str(target)),)
        return error
    if isinstance(error, OSError):
        named = FacetrackError(f"{target}: cannot write ({error.strerror or error})")
        named.__cause__ = error
        return named
    return error


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success.

    The temporary name keeps the target's extension (``suffix`` overrides it) so that
    writers which choose a format from the extension (OpenCV, matplotlib) still work; it
    names this host and process, and the temporaries of ``target`` that ended processes of
    this host left are removed first (:func:`_remove_orphans`).
    On any exception the temporary file is removed and ``target`` is left untouched; the
    error names ``target``, never the temporary file (``_named_as_target``).

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "out.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "out.txt").read_text()
    'hello'
    """
    target = Path(target)
    _check_parent(target)
    ext = target.suffix if suffix is None else suffix
    _remove_orphans(target, ext)
    try:
        fd, name = tempfile.mkstemp(
            prefix=f".{target.stem}.{_host()}-{os.getpid()}-", suffix=f".part{ext}",
            dir=target.parent,
        )
    except OSError as exc:
        raise FacetrackError(f"{target}: cannot write ({exc.strerror})") from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if tmp.exists():  # mkstemp makes the file owner-only; outputs get the umask's mode
            os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException as error:
        tmp.unlink(missing_ok=True)
        named = _named_as_target(error, tmp, target)
        if named is error:
            raise
        raise named from error


def _host() -> str:
    """This host's mark in temporary names: its name's CRC-32, 8 hex digits (a host name
    may hold dots, which would read as another target's name)."""
    return f"{zlib.crc32(socket.gethostname().encode()):08x}"


def _temporaries(target: Path, ext: str) -> Iterator[tuple[Path, str]]:
    """The temporary files :func:`atomic_path` makes for ``target`` (with extension
    ``ext``) that are there now, each with the part of its name between stem and suffix."""
    prefix, suffix = f".{target.stem}.", f".part{ext}"
    for tmp in target.parent.glob(f"{glob.escape(prefix)}*{glob.escape(suffix)}"):
        middle = tmp.name[len(prefix):-len(suffix)]
        if "." not in middle:  # with a dot, another target's: ".a.b.x.part.csv" is a.b.csv's
            yield tmp, middle


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # OverflowError: no pid is that large
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _remove_orphans(target: Path, ext: str) -> None:
    """Delete the temporaries of ``target`` left by processes of this host that have ended
    (killed before their clean-up ran). Those of another host, of a running process (which
    may be writing ``target`` now) or not named by :func:`atomic_path` stay."""
    host = _host()
    for tmp, middle in _temporaries(target, ext):
        owner = middle.split("-")
        if len(owner) == 3 and owner[0] == host and owner[1].isdigit() \
                and not _running(int(owner[1])):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def remove_partials(target: str | os.PathLike[str]) -> list[Path]:
    """Delete every temporary file :func:`atomic_path` left beside ``target`` (whatever
    process or host made it); returns those removed. Call it only once no writer of
    ``target`` is still running, e.g. after the workers of a cluster that may have been
    killed mid-write (a killed process never runs its clean-up).
    """
    target = Path(target)
    removed = []
    for tmp, _ in _temporaries(target, target.suffix):
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
            removed.append(tmp)
    return removed


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike[str], replace: bool = False) -> Iterator[Path]:
    """Yield a temporary directory beside ``target``; move it onto ``target`` on success.

    ``target`` must not exist or be an empty directory, unless ``replace`` is set, in
    which case an existing ``target`` is removed only once the new one is complete
    (callers decide about --force). On failure the temporary directory is removed and
    ``target`` is left as it was; an error raised in the block names ``target``, never the
    temporary directory (``_named_as_target``).
    """
    target = Path(target)
    _check_parent(target)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent))
    except OSError as exc:
        raise FacetrackError(f"{target}: cannot write ({exc.strerror})") from None
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if target.exists():
            if replace:
                shutil.rmtree(target)
            else:
                target.rmdir()
        os.replace(tmp, target)
    except BaseException as error:
        shutil.rmtree(tmp, ignore_errors=True)
        named = _named_as_target(error, tmp, target)
        if named is error:
            raise
        raise named from error


@contextlib.contextmanager
def scratch_dir(kind: str) -> Iterator[Path]:
    """A temporary folder for a run's working files, removed on leaving the block.

    It lies in the system's temporary folder, named ``facetrack-<kind>-<host>-<pid>-...``
    (:func:`_host`): the folders of ``kind`` that ended processes of this host left there
    (killed before their clean-up ran, as a SIGKILL does) are removed first. Those of a
    running process or of another host stay.
    """
    root = Path(tempfile.gettempdir())
    prefix, host = f"facetrack-{kind}-", _host()
    for old in root.glob(f"{glob.escape(prefix + host)}-*"):
        owner = old.name[len(prefix):].split("-")
        if len(owner) == 3 and owner[1].isdigit() and not _running(int(owner[1])):
            shutil.rmtree(old, ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix=f"{prefix}{host}-{os.getpid()}-", dir=root) as tmp:
        yield Path(tmp)


def write_text(target: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
