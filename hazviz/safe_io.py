"""Writing outputs so that nothing is half-written, overwritten by surprise, or written where it must not be.

- :func:`write_text` / :func:`write_bytes`: a temp file beside the target, then ``os.replace``; a
  reader sees the old file or the new one, never a torn one, and a failure leaves the old one.
- :func:`staged_folder`: a dataset is written into a hidden temp sibling and renamed into place at
  the end; an interruption leaves nothing at the target. The staged folder holds
  :data:`INCOMPLETE_MARKER` until the rename, so a reader pointed at it knows.
- :func:`check_writable`: commands that compute for minutes check their output paths first.
- Only a regular file (or a new path) is ever replaced: a device, FIFO or socket at an output path
  is refused (:func:`refuse_special`), except ``-`` (standard output) and ``/dev/stdout``,
  ``/dev/stderr`` and ``/dev/fd/N``, which :func:`write_bytes` writes in place as the stream they
  are (:func:`is_stream`). A new file's mode follows the umask.
- :func:`read_bytes_limited` / :func:`read_text_limited`: input files are read with a size cap,
  so ``/dev/zero`` or a runaway file is refused instead of filling memory.
- :func:`partial_name`: where an interrupted recording is kept (``NAME.partial.rrd``), in sight.
- :func:`stale_partials`: the hidden folders a killed :func:`staged_folder` left beside a target.
- :func:`refuse_input_overwrite`, :func:`refuse_overlap`: no command writes over its own input.
- :func:`confined`: a path taken from a client (the web panel) resolved strictly inside one folder.

Every refusal raises :class:`OutputError`, a user error naming the path.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import stat
import sys
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from hazviz.errors import DatasetError, OutputError

INCOMPLETE_MARKER = ".hazviz-incomplete"
"""File inside a dataset folder that is still being written (or whose writer was killed)."""


STDOUT = "-"
"""The output path that means standard output."""
STREAM_PATHS = ("/dev/stdout", "/dev/stderr")
"""Paths a user names to mean a stream of this process; written in place, never replaced."""


def _describe(exc: OSError) -> str:
    return exc.strerror or str(exc)


def is_stream(path: str | Path) -> bool:
    """True for an output path that means a stream of this process: ``-`` (standard output),
    ``/dev/stdout``, ``/dev/stderr`` and ``/dev/fd/N`` (a shell's process substitution)."""
    text = str(path)
    return text == STDOUT or text in STREAM_PATHS or text.startswith("/dev/fd/")


def special_kind(path: str | Path) -> str | None:
    """What non-regular file is at ``path`` (symlinks followed): "a folder", "a device", "a FIFO",
    "a socket"; None for a regular file or nothing there."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def refuse_special(path: str | Path, what: str = "output") -> None:
    """Raise :class:`OutputError` when something other than a regular file is at ``path``: hazviz
    replaces regular files only (an atomic rename over ``/dev/null`` would destroy the device)."""
    kind = special_kind(path)
    if kind == "a folder":
        raise OutputError(f"{what} {path}: is a folder, not a file")
    if kind is not None:
        stream = " (use - for standard output)" if what != "recording" else ""
        raise OutputError(f"{what} {path}: is {kind}, not a regular file; hazviz replaces only regular files, "
                          f"give a new path{stream}")


def _write_stream(path: str | Path, data: bytes) -> Path:
    try:
        if str(path) == STDOUT:
            sys.stdout.flush()
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        else:
            with open(path, "wb") as f:  # the stream itself, never a file put in its place
                f.write(data)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_describe(exc)})") from None
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents created); a stream (:func:`is_stream`) is
    written in place. Raises :class:`OutputError`, for a device, FIFO or socket at ``path`` too."""
    if is_stream(path):
        return _write_stream(path, data)
    path = Path(path)
    refuse_special(path, "output")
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
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 is for while it is being written
        refuse_special(path, "output")  # something may have appeared there meanwhile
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
    be created or written to, a device, FIFO or socket at ``path``. A stream (:func:`is_stream`)
    passes. Creates the parent folders; writes nothing else."""
    if is_stream(path) and what != "recording":
        return Path(path)
    path = Path(path)
    refuse_special(path, what)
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


def read_bytes_limited(path: str | Path, limit: int, what: str = "file",
                       error: type[Exception] = DatasetError) -> bytes:
    """The bytes of ``path``; ``error`` naming the file when it holds more than ``limit`` bytes.

    Reads at most ``limit + 1`` bytes, so ``/dev/zero``, an endless FIFO or a huge file costs no
    more memory than the limit. OSError (missing, unreadable) passes to the caller.
    """
    too_large = error(f"{what} {path}: larger than {_size(limit)}, the most hazviz reads; is it the right file?")
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        if stat.S_ISREG(st.st_mode):
            if st.st_size > limit:
                raise too_large
            data = f.read()
        else:  # a device or pipe has no size: read it in pieces, never more than the limit
            pieces, total = [], 0
            while total <= limit:
                piece = f.read(min(1 << 20, limit + 1 - total))
                if not piece:
                    break
                pieces.append(piece)
                total += len(piece)
            data = b"".join(pieces)
    if len(data) > limit:
        raise too_large
    return data


def read_text_limited(path: str | Path, limit: int, what: str = "file",
                      error: type[Exception] = DatasetError) -> str:
    """:func:`read_bytes_limited` decoded as UTF-8 (``UnicodeDecodeError`` passes to the caller)."""
    return read_bytes_limited(path, limit, what, error).decode("utf-8")


def _size(n: int) -> str:
    for unit, factor in (("GB", 1 << 30), ("MB", 1 << 20), ("kB", 1 << 10)):
        if n >= factor:
            return f"{n / factor:g} {unit}"
    return f"{n} bytes"


def partial_name(path: str | Path) -> Path:
    """``DIR/NAME.rrd`` -> ``DIR/NAME.partial.rrd``: where an incomplete recording is kept."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial{path.suffix}")


def _staging_prefix(target: Path) -> str:
    return f".{target.name}."


def _writer_is_gone(staging: Path) -> bool:
    """True when the staging folder's writer, named in its marker, is a dead process of this host;
    an empty staging folder has nothing to lose either."""
    marker = staging / INCOMPLETE_MARKER
    try:
        if not any(staging.iterdir()):
            return True
        fields = dict(part.split("=", 1) for part in marker.read_text(encoding="utf-8").split() if "=" in part)
        pid, host = int(fields["pid"]), fields["host"]
    except (OSError, KeyError, ValueError):
        return False
    if host != socket.gethostname():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def stale_partials(target: str | Path) -> list[Path]:
    """The hidden staging folders beside ``target`` (``.NAME.*.partial``) that an interrupted
    :func:`staged_folder` left: each holds :data:`INCOMPLETE_MARKER` or nothing at all."""
    target = Path(target)
    try:
        siblings = list(target.parent.iterdir())
    except OSError:
        return []
    return sorted(p for p in siblings if p.name.startswith(_staging_prefix(target)) and p.name.endswith(".partial")
                  and p.is_dir() and not p.is_symlink()
                  and ((p / INCOMPLETE_MARKER).is_file() or not any(p.iterdir())))


def _remove_stale_partials(target: Path) -> None:
    """Remove the staging folders of ``target`` whose writer is gone (see :func:`_writer_is_gone`)."""
    for p in stale_partials(target):
        if _writer_is_gone(p):
            shutil.rmtree(p, ignore_errors=True)


def refuse_overlap(out_folder: str | Path, source_root: str | Path) -> None:
    """Raise :class:`OutputError` when the output folder ``out_folder`` is the input ``source_root``,
    lies inside it, or holds it (replacing it with ``--force`` would delete the input)."""
    out, src = Path(out_folder).resolve(), Path(source_root).resolve()
    if out == src:
        raise OutputError(f"{out_folder}: is the input {source_root} itself; write the output to a new folder")
    if src in out.parents:
        raise OutputError(f"{out_folder}: lies inside the input {source_root}; write the output outside it")
    if out in src.parents:
        raise OutputError(f"{out_folder}: holds the input {source_root}, which replacing it would delete; "
                          f"write the output elsewhere")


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
    staging: Path | None = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_partials(target)
        staging = Path(tempfile.mkdtemp(prefix=_staging_prefix(target), suffix=".partial", dir=target.parent))
        (staging / INCOMPLETE_MARKER).write_text(f"being written by hazviz, not a complete dataset: "
                                                 f"pid={os.getpid()} host={socket.gethostname()}\n", encoding="utf-8")
    except OSError as exc:
        if staging is not None:  # a full disk fails here, after the folder itself was made
            shutil.rmtree(staging, ignore_errors=True)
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
