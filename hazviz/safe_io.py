"""Writing outputs so that nothing is half-written, overwritten by surprise, or written where it must not be.

- :func:`write_text` / :func:`write_bytes`: a temp file beside the target, then ``os.replace``; a
  reader sees the old file or the new one, never a torn one, and a failure leaves the old one.
- :func:`staged_folder`: a dataset is written into a hidden temp sibling and renamed into place at
  the end; an interruption leaves nothing at the target. The staged folder holds
  :data:`INCOMPLETE_MARKER` until the rename, so a reader pointed at it knows.
- :func:`check_writable`: commands that compute for minutes check their output paths first.
- :func:`refuse_input_overwrite`: no command writes over its own input dataset.
- :func:`confined`: a path taken from a client (the web panel) resolved strictly inside one folder.

Every refusal raises :class:`OutputError`, a user error naming the path.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from hazviz.errors import OutputError

INCOMPLETE_MARKER = ".hazviz-incomplete"
"""File inside a dataset folder that is still being written (or whose writer was killed)."""


def _describe(exc: OSError) -> str:
    return exc.strerror or str(exc)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents created). Raises :class:`OutputError`."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_describe(exc)})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():  # keep the file's permissions, as an in-place write would
            with contextlib.suppress(OSError):
                shutil.copymode(path, tmp)
        else:
            os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({_describe(exc)})") from None
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically. Raises :class:`OutputError`."""
    return write_bytes(path, text.encode("utf-8"))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_writable(path: str | Path, what: str = "output") -> Path:
    """Fail now, not after the work, if ``path`` cannot be written: a folder, or a folder that cannot
    be created or written to. Creates the parent folders; writes nothing else."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path}: is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path.parent):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot write there ({_describe(exc)})") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{what} {path}: the file is read-only")
    return path


def refuse_input_overwrite(outputs: Iterable[str | Path | None], dataset_root: str | Path,
                           inputs: Iterable[str] = ("camera_intrinsic.json", "annotations.json", "color", "depth")) -> None:
    """Raise :class:`OutputError` when an output would land on the input dataset's own files."""
    root = Path(dataset_root).resolve()
    # A recording file (a bag) is its own input, with its ground truth beside it.
    protected = ([root, root.with_name(f"{root.stem}.annotations.json")] if root.is_file()
                 else [root / name for name in inputs])
    for out in outputs:
        if out is None:
            continue
        target = Path(out).resolve()
        if any(target == p or p in target.parents for p in protected):
            raise OutputError(f"{out}: is part of the input dataset {root}; write the output elsewhere")


def folder_is_empty(path: Path) -> bool:
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


@contextlib.contextmanager
def staged_folder(target: str | Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a temp folder beside ``target`` to write into; on success it becomes ``target``.

    A non-empty ``target`` is refused unless ``force`` (then it is replaced, and only once the new
    one is complete). On any exception, Ctrl-C included, the temp folder is removed and ``target``
    is untouched.
    """
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: exists and is not a folder")
    if not force and not folder_is_empty(target):
        raise OutputError(f"{target}: is not empty; choose a new folder or pass --force to replace it")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
        (staging / INCOMPLETE_MARKER).write_text("being written by hazviz; not a complete dataset\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{target}: cannot write ({_describe(exc)})") from None
    try:
        yield staging
        (staging / INCOMPLETE_MARKER).unlink()
        os.chmod(staging, 0o777 & ~_umask())  # mkdtemp's 0700 is for while it is partial
        old = None
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.replace(target, old)
        os.replace(staging, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(exc, OSError):
            raise OutputError(f"{target}: cannot write ({_describe(exc)})") from None
        raise


# one path component: file systems take 255 bytes, and the hidden temp file written beside it
# (".NAME.xxxxxxxx.partial") needs room for its prefix and suffix
NAME_MAX_BYTES = 200


def _check_name_parts(text: str, rel: Path) -> None:
    """Refuse control characters (a NUL, a newline) and components too long for a file system."""
    bad = next((c for c in text if ord(c) < 0x20 or ord(c) == 0x7F), None)
    if bad is not None:
        raise OutputError(f"{text[:40]!r}: a file name may not hold control characters ({bad!r})")
    long = next((part for part in rel.parts if len(part.encode("utf-8", "surrogateescape")) > NAME_MAX_BYTES), None)
    if long is not None:
        raise OutputError(f"{long[:40]}…: a file name of {len(long.encode('utf-8', 'surrogateescape'))} bytes; "
                          f"the most is {NAME_MAX_BYTES} bytes")


def confined(folder: str | Path, name: str | Path) -> Path:
    """``name`` resolved inside ``folder``: relative, no ``..``, no symlink leading out.

    Raises :class:`OutputError` otherwise. The folder itself is created.
    """
    root = Path(folder).expanduser()
    rel = Path(str(name).strip())
    if not str(rel) or str(rel) == ".":
        raise OutputError("no file name given")
    _check_name_parts(str(name).strip(), rel)
    if rel.is_absolute() or rel.drive:
        raise OutputError(f"{name}: give a name inside {root}, not an absolute path")
    if ".." in rel.parts:
        raise OutputError(f"{name}: '..' is not allowed; files go inside {root}")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{root}: cannot create the output folder ({_describe(exc)})") from None
    real_root = root.resolve()
    target = (real_root / rel).resolve()  # follows every symlink on the way
    if real_root not in target.parents:
        raise OutputError(f"{name}: leads outside {root} (through a symlink)")
    return target
