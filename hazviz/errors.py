"""The errors a user can cause by bad input. The CLI prints them in one line, never a traceback.

Exit codes: 0 success, 1 a user error (bad input, a bad path, an unreachable viewer), 2 argparse's
usage error (an unknown flag, a malformed flag value), 130 Ctrl-C.
"""

from hazviz.data.dataset import DatasetError
from hazviz.params import ParamError
from hazviz.safe_io import OutputError

USER_ERROR_EXIT = 1
USAGE_ERROR_EXIT = 2  # what argparse exits with
INTERRUPTED_EXIT = 130


class ModelError(ValueError):
    """A detector model is missing, unreadable or has an unexpected shape. The message names the file."""


class RecordingError(RuntimeError):
    """rerun refused what the user asked for: an unreachable or malformed viewer URL, a file it cannot
    write, a flush that timed out. The message names the URL or file."""


class ServerError(RuntimeError):
    """A server (rerun's viewer, the viser panel) could not start; the message says why (binary
    missing, ports busy, exited, no answer in time)."""


USER_ERRORS: tuple[type[BaseException], ...] = (DatasetError, ParamError, ModelError, OutputError, RecordingError,
                                                ServerError, OSError)
"""Every OS error is the user's to fix (a path that is missing, unreadable, a folder, read-only)."""


def user_message(exc: BaseException) -> str:
    """One line for a user error: an OSError names its file(s) and the reason, not an errno dump."""
    if isinstance(exc, OSError) and exc.filename:
        names = f"{exc.filename} -> {exc.filename2}" if exc.filename2 else str(exc.filename)
        return f"{names}: {exc.strerror or exc}"
    return " ".join(str(exc).split()) or type(exc).__name__
