"""Write outputs atomically: a temporary file beside the target, renamed into place.

An interrupted or failed run never leaves a half-written file under the final name.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import tempfile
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
    writers which choose a format from the extension (OpenCV, matplotlib) still work.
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
    try:
        fd, name = tempfile.mkstemp(
            prefix=f".{target.stem}.", suffix=f".part{ext}", dir=target.parent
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


def remove_partials(target: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files :func:`atomic_path` left beside ``target`` when the
    process writing them was killed (its clean-up never ran); returns those removed.

    A temporary file may itself be the target of another :func:`atomic_path` (the state
    files of ``track``, written inside the pair's own temporaries so that both land or
    neither): the temporaries of each one removed are removed with it, and listed after it.
    Call it only once no writer of ``target`` is still running.
    """
    target = Path(target)
    prefix, suffix = f".{target.stem}.", f".part{target.suffix}"
    removed = []
    for tmp in target.parent.glob(f"{glob.escape(prefix)}*{glob.escape(suffix)}"):
        if "." in tmp.name[len(prefix):-len(suffix)]:  # mkstemp's part has no dot: another
            continue  # target's, e.g. ".a.b.x1y2.part.csv" of a.b.csv, not a.csv's
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
            removed.append(tmp)
        removed.extend(remove_partials(tmp))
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


def write_text(target: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
