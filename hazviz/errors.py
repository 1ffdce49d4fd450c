"""The errors a user can cause by bad input. The CLI prints them in one line, never a traceback."""

from hazviz.data.dataset import DatasetError
from hazviz.params import ParamError


class ModelError(ValueError):
    """A detector model is missing, unreadable or has an unexpected shape. The message names the file."""


USER_ERRORS = (DatasetError, ParamError, ModelError, FileNotFoundError)
