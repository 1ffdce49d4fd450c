"""Every error a user can cause, and the exit codes. The CLI prints one of these in one line, never a traceback.

Which type means what (each message names the file, flag, parameter or URL at fault):

- :class:`DatasetError`: an input the user pointed at cannot be read as what it should be, or
  lacks what an option names: a dataset folder, a recording (bag, TUM sequence) and its topics, an
  annotations file, a frame's pixels, an eval report or plot, a live camera that is not there.
- :class:`ParamError`: a parameter or option is invalid in itself or does not apply: a
  ``stage.name`` value or key, a params file, a command-line flag's value, a source option the
  source does not take.
- :class:`OutputError`: an output path cannot or must not be written.
- :class:`ModelError`: a detector model cannot be loaded or run as asked: a missing or unreadable
  file, an unexpected input or output layout, class names that do not fit, an execution provider
  this onnxruntime lacks.
- :class:`RecordingError`: rerun refused a recording: a malformed or unreachable viewer URL, a
  file it cannot write, a flush that timed out.
- :class:`ServerError`: a server hazviz starts or a cluster it joins could not be started or
  reached (rerun's viewer, the viser panel, a Ray cluster).

Every OSError is the user's to fix too (a path that is missing, unreadable, a folder, read-only).

Exit codes: 0 success, 1 a user error (any of the above), 2 argparse's usage error (an unknown
flag, a malformed flag value), 3 ``eval --check`` found a target not met, 130 Ctrl-C.
"""

from __future__ import annotations

import difflib
from typing import Any

USER_ERROR_EXIT = 1
USAGE_ERROR_EXIT = 2  # what argparse exits with
TARGET_MISSED_EXIT = 3
INTERRUPTED_EXIT = 130


class DatasetError(ValueError):
    """An input (dataset, recording, annotations, report) is missing or invalid. The message names the file and the problem."""


class ParamError(ValueError):
    """A parameter value, key, params file or command-line option is invalid. The message names it."""


class OutputError(ValueError):
    """An output path cannot or must not be written; the message names it and says why."""


class ModelError(ValueError):
    """A detector model is missing, unreadable or has an unexpected shape. The message names the file."""


class RecordingError(RuntimeError):
    """rerun refused what the user asked for: an unreachable or malformed viewer URL, a file it cannot
    write, a flush that timed out. The message names the URL or file."""


class ServerError(RuntimeError):
    """A server (rerun's viewer, the viser panel) or a Ray cluster could not be started or reached;
    the message says why (binary missing, ports busy, exited, no answer in time, no cluster there)."""


USER_ERRORS: tuple[type[BaseException], ...] = (DatasetError, ParamError, ModelError, OutputError, RecordingError,
                                                ServerError, OSError)


def user_message(exc: BaseException) -> str:
    """One line for a user error: an OSError names its file(s) and the reason, not an errno dump;
    the exception's notes (what was kept of an interrupted output) follow it."""
    notes = "".join(f"; {note}" for note in getattr(exc, "__notes__", ()))
    if isinstance(exc, OSError) and exc.filename:
        names = f"{exc.filename} -> {exc.filename2}" if exc.filename2 else str(exc.filename)
        return f"{names}: {exc.strerror or exc}{notes}"
    return (" ".join(str(exc).split()) or type(exc).__name__) + notes


def did_you_mean(word: str, known: Any, limit: int = 3) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``known`` (any iterable of names, at most
    ``limit`` of them), else ``""``.

    A bare name (``overlap``) also matches the key it ends (``tiles.overlap``).
    """
    known = list(known)
    tails = [k for k in known if k.rsplit(".", 1)[-1] == word]
    close = tails or difflib.get_close_matches(word, known, n=limit, cutoff=0.6)
    if not close:
        return ""
    return " (did you mean " + " or ".join(repr(c) for c in close) + "?)"
