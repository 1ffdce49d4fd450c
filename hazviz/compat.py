"""What Python 3.11 added to the standard library that hazviz uses, for Python 3.10:
``tomllib`` (the ``tomli`` backport, which the package installs there) and ``StrEnum``."""

from __future__ import annotations

import sys
from enum import Enum

if sys.version_info >= (3, 11):
    import tomllib
    from enum import StrEnum
else:
    import tomli as tomllib

    class StrEnum(str, Enum):
        """An enum whose members are their string values: ``str(m)``, ``f"{m}"`` and
        ``m == "value"`` all give the value, as with Python 3.11's ``enum.StrEnum``."""

        def __str__(self) -> str:
            return str.__str__(self)

__all__ = ["StrEnum", "tomllib"]
