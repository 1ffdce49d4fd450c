"""The ``hazviz`` command: one thin subcommand per job.

Each subcommand lives in its own module, which exposes ``configure(parser)`` and ``main(args)``.
Modules are imported only when their subcommand runs, so ``hazviz --help`` stays fast.

Every command takes ``-v`` (more log output; ``-vv`` also other libraries' debug output) and
``-q`` (warnings and errors only, no progress bars; ``-qq`` errors only), before or after its
name; ``args.quiet`` tells a command to print no progress.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("hazviz.data.info", "validate a dataset, bag or other source and print what it holds"),
    "import": ("hazviz.data.import_source", "convert a bag, TUM sequence or other source to the dataset folder layout"),
    "synth": ("hazviz.synth.cli", "generate a synthetic RGB-D hazmat dataset"),
    "run": ("hazviz.viz.recording.run", "run the pipeline over frames and record every stage to rerun"),
    "demo": ("hazviz.viz.recording.run", "record the bundled sample with the shipped model to recordings/demo.rrd"),
    "app": ("hazviz.viz.app.launch", "live tuning app: viser panel + rerun viewer"),
    "eval": ("hazviz.eval.cli", "COCO evaluation: baseline vs. baseline-tiled vs. rectified"),
    "sweep": ("hazviz.eval.sweep", "evaluate a parameter grid"),
    "params": ("hazviz.params_cli", "list every parameter with its default, range, unit and help"),
    "export": ("hazviz.export", "PNG stills, an MP4 and eval plots for slides, drawn without a viewer"),
    "bench": ("hazviz.bench", "per-stage timings vs. the paper-faithful configuration"),
    "train": ("hazviz.training.cli", "train the canonical-view detector (needs the [train] extra)"),
}


def _load(name: str):
    module = importlib.import_module(COMMANDS[name][0])
    configure = getattr(module, f"configure_{name}", None) or module.configure
    main = getattr(module, f"main_{name}", None) or module.main
    return configure, main


def _verbosity_arguments() -> argparse.ArgumentParser:
    # SUPPRESS: a flag given before the command name is not reset by the subcommand's default
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (-vv: also other libraries' debug output)")
    common.add_argument("-q", "--quiet", action="count", default=argparse.SUPPRESS,
                        help="only warnings and errors, and no progress bars (-qq: errors only)")
    return common


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    from hazviz import __version__

    common = _verbosity_arguments()
    parser = argparse.ArgumentParser(prog="hazviz", description="Plane-rectified hazmat sign detection, visualised.",
                                     parents=[common])
    parser.add_argument("--version", action="version", version=f"hazviz {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, parents=[common])
        if name == only:
            _load(name)[0](p)
    return parser


class _Format(logging.Formatter):
    """``hazviz: message`` for information, ``hazviz: warning: message`` above; with -v, the logger too."""

    def __init__(self, verbose: bool):
        super().__init__()
        self.verbose = verbose

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno < logging.WARNING else f"{record.levelname.lower()}: "
        where = f"[{record.name}] " if self.verbose else ""
        return f"hazviz: {level}{where}{record.getMessage()}"


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record comes (a redirect made later still works)."""

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging(verbose: int = 0, quiet: int = 0) -> int:
    """Map -v/-q to logging levels: hazviz's own messages at INFO by default, DEBUG with -v, WARNING
    with -q, ERROR with -qq; other libraries at WARNING unless -vv. Returns hazviz's level."""
    level = min(logging.ERROR, max(logging.DEBUG, logging.INFO + 10 * (quiet - verbose)))
    handler = _StderrHandler()
    handler.setFormatter(_Format(verbose > 0))
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h.formatter, _Format)]:
        root.removeHandler(old)  # main() run twice in one process (tests) keeps one handler
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose >= 2 else max(level, logging.WARNING))
    logging.getLogger("hazviz").setLevel(level)
    return level


# Options whose value may start with "-" (a frame slice such as "-1:"); argparse would take such a
# value for an option of its own.
SLICE_OPTIONS = ("--frames",)


def join_slice_values(argv: list[str]) -> list[str]:
    """``["--frames", "-3:"]`` -> ``["--frames=-3:"]``, so a negative slice start reaches its option."""
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in SLICE_OPTIONS:
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; the exit codes are documented in :mod:`hazviz.errors`."""
    argv_given = argv
    argv = join_slice_values(list(sys.argv[1:] if argv is None else argv))
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        build_parser().parse_args(argv or ["--help"])
        return 2
    args = build_parser(only=command).parse_args(argv)
    args.verbose, args.quiet = getattr(args, "verbose", 0), getattr(args, "quiet", 0)
    configure_logging(args.verbose, args.quiet)
    from hazviz.errors import INTERRUPTED_EXIT, USER_ERROR_EXIT, USER_ERRORS, user_message

    try:
        code = int(_load(command)[1](args) or 0)
    except USER_ERRORS as exc:
        print(f"hazviz {command}: error: {user_message(exc)}", file=sys.stderr)
        code = USER_ERROR_EXIT
    except KeyboardInterrupt:
        print(f"hazviz {command}: interrupted", file=sys.stderr)
        code = INTERRUPTED_EXIT
    if argv_given is None:  # a process of its own: a client stuck on a dead connection must not hold its exit
        from hazviz.net import exit_if_abandoned

        exit_if_abandoned(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
