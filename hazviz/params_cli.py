"""The parameters on the command line: ``--params FILE``, ``--set stage.name=value``, ``--model``,
``--names``, and the ``hazviz params`` command that lists them."""

from __future__ import annotations

from typing import Any

from hazviz.errors import ParamError
from hazviz.params import Params
from hazviz.params_text import describe


def configure_params(parser: Any) -> None:
    """``hazviz params``: list every parameter."""
    parser.add_argument("--markdown", action="store_true", help="print a markdown table instead of aligned text")
    parser.add_argument("--params", metavar="FILE",
                        help="show the values of this params file or preset (paper, default) beside the defaults")


def main_params(args: Any) -> int:
    print(describe(args.markdown, Params.load(args.params) if args.params else None), end="")
    return 0


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse a CLI ``stage.name=value`` assignment (the value is validated by :meth:`Params.update`)."""
    key, sep, value = text.partition("=")
    if not sep:
        raise ParamError(f"--set {text!r}: expected stage.name=value")
    return key.strip(), value.strip()


def add_cli_arguments(parser: Any) -> None:
    """Add ``--params FILE`` and repeatable ``--set stage.name=value`` to an argparse parser."""
    parser.add_argument("--params", metavar="FILE", help="params file (.toml/.json) or preset name: paper, default")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="set_params",
                        help="override one parameter, repeatable, e.g. tiles.overlap=0.25; "
                             "`hazviz params` lists every key with its default, range and unit")


def from_cli(args: Any) -> Params:
    """The :class:`Params` that ``--params``, ``--set`` and the optional ``--model``, ``--names`` and
    ``--names-override`` describe.

    ``args.model`` and ``args.names`` (when the command has those flags and they were given)
    override ``detector.model`` and ``detector.names`` after the params file and the ``--set``
    overrides; ``--names-override`` sets ``detector.names_override``.
    """
    params = Params.load(args.params) if getattr(args, "params", None) else Params()
    overrides = dict(parse_assignment(a) for a in getattr(args, "set_params", []) or [])
    for flag, key in (("model", "detector.model"), ("names", "detector.names")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = str(value)
    if getattr(args, "names_override", False):
        overrides["detector.names_override"] = True
    return params.update(overrides) if overrides else params


def add_model_arguments(parser: Any) -> None:
    """``--model FILE``, ``--names FILE`` and ``--names-override``: the detector, and class names for a
    model without them (or in place of its own)."""
    parser.add_argument("--model", metavar="FILE", default=None,
                        help="ONNX detector: the shipped one by default, or your own YOLO export (see the README)")
    parser.add_argument("--names", metavar="FILE", default=None,
                        help="class names for a model whose metadata has none: an Ultralytics data.yaml "
                             "or a text file with one name per line; refused when the model's own names differ")
    parser.add_argument("--names-override", action="store_true",
                        help="use --names even where the model's own names differ from them")
