"""The ``hazviz`` command: one thin subcommand per job.

Each subcommand lives in its own module, which exposes ``configure(parser)`` and ``main(args)``.
Modules are imported only when their subcommand runs, so ``hazviz --help`` stays fast.

Every command takes ``-v`` (more log output; ``-vv`` also other libraries' debug output) and
``-q`` (warnings and errors only, no progress bars; ``-qq`` errors only), before or after its
name; ``args.quiet`` tells a command to print no progress.

Flags are never abbreviated (``--frame`` is not ``--frames``); an unknown flag or command is a
usage error under that command's own usage, with the closest known one suggested.
``hazviz --print-completion bash|zsh|tcsh`` prints a shell completion script (shtab).
``python -m hazviz`` is the same command.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import signal
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("hazviz.data.info", "validate a dataset, bag or other source and print what it holds"),
    "import": ("hazviz.data.import_source", "convert a bag, TUM sequence or other source to the dataset folder layout"),
    "synth": ("hazviz.synth.cli", "generate a synthetic RGB-D hazmat dataset"),
    "run": ("hazviz.viz.recording.run", "run the pipeline over frames and record every stage to rerun"),
    "demo": ("hazviz.viz.recording.run", "record the bundled sample with the shipped model to recordings/demo.rrd"),
    "app": ("hazviz.viz.app.launch", "live tuning app: viser panel + rerun viewer"),
    "annotate": ("hazviz.viz.app.annotate.launch", "label your own frames in the rectified views: COCO ground truth for eval"),
    "eval": ("hazviz.eval.cli", "COCO evaluation: baseline vs. baseline-tiled vs. rectified"),
    "sweep": ("hazviz.eval.sweep", "evaluate a parameter grid"),
    "params": ("hazviz.params_cli", "list every parameter with its default, range, unit and help"),
    "export": ("hazviz.export", "PNG stills, an MP4 and eval plots for slides, drawn without a viewer"),
    "bench": ("hazviz.bench", "per-stage timings vs. the paper-faithful configuration"),
    "train": ("hazviz.training.cli", "train the canonical-view detector (needs the [train] extra)"),
}


def _load(name: str):
    with _extra_hint(name):
        module = importlib.import_module(COMMANDS[name][0])
    configure = getattr(module, f"configure_{name}", None) or module.configure
    main = getattr(module, f"main_{name}", None) or module.main

    def run(args: argparse.Namespace):
        with _extra_hint(name):
            return main(args)

    return configure, run


@contextlib.contextmanager
def _extra_hint(command: str):
    """A module of an optional extra that is not installed ends the command with one line naming
    the extra (``hazviz app needs the app extra: pip install 'hazviz[app]'``) and exit code 1."""
    try:
        yield
    except ModuleNotFoundError as exc:
        from hazviz.extras import extra_hint, missing_extra

        extra = missing_extra(exc)
        if extra is None:
            raise
        raise SystemExit(extra_hint(f"hazviz {command}", extra)) from None


def _verbosity_arguments() -> argparse.ArgumentParser:
    # SUPPRESS: a flag given before the command name is not reset by the subcommand's default
    common = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (-vv: also other libraries' debug output)")
    common.add_argument("-q", "--quiet", action="count", default=argparse.SUPPRESS,
                        help="only warnings and errors, and no progress bars (-qq: errors only)")
    return common


COMPLETION_SHELLS = ("bash", "zsh", "tcsh")


def build_parser(only: str | None = None, every: bool = False) -> argparse.ArgumentParser:
    """The ``hazviz`` parser with the flags of subcommand ``only`` (or, with ``every``, of all of
    them); ``parser.commands`` maps each subcommand name to its parser."""
    from hazviz import __version__

    common = _verbosity_arguments()
    parser = argparse.ArgumentParser(prog="hazviz", description="Plane-rectified hazmat sign detection, visualised.",
                                     parents=[common], allow_abbrev=False)
    parser.add_argument("--version", action="version", version=f"hazviz {__version__}")
    parser.add_argument("--print-completion", choices=COMPLETION_SHELLS, metavar="SHELL",
                        help="print a completion script for SHELL (bash, zsh or tcsh), e.g. "
                             "hazviz --print-completion bash > ~/.local/share/bash-completion/completions/hazviz")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, parents=[common], allow_abbrev=False)
        if name == only:
            _load(name)[0](p)
        elif every:
            try:
                _load(name)[0](p)
            except Exception:  # a command whose extra is not installed completes without its flags
                pass
    parser.commands = sub.choices  # type: ignore[attr-defined]
    return parser


def unknown_arguments(extras: list[str], parser: argparse.ArgumentParser) -> str:
    """The usage error for arguments ``parser`` does not take, the closest known flag suggested."""
    from hazviz.params import did_you_mean

    flags = [f for f in parser._option_string_actions if f.startswith("--")]
    hints = [did_you_mean(a.split("=", 1)[0], flags, limit=1) for a in extras if a.startswith("-")]
    return f"unrecognized arguments: {' '.join(extras)}" + "".join(h for h in hints if h)


def completion_script(shell: str) -> str:
    """The shell completion script of every command and flag (shtab), file arguments completing paths."""
    try:
        import shtab
    except ImportError:
        from hazviz.errors import ParamError

        raise ParamError("--print-completion needs shtab: pip install shtab") from None
    parser = build_parser(every=True)
    for command in parser.commands.values():  # type: ignore[attr-defined]
        for action in command._actions:
            metavar = action.metavar if isinstance(action.metavar, str) else ""
            if metavar == "DIR":
                action.complete = shtab.DIRECTORY  # type: ignore[attr-defined]
            elif metavar in ("FILE", "SOURCE", "OUT", "MODEL") or "." in metavar:
                action.complete = shtab.FILE  # type: ignore[attr-defined]
    return shtab.complete(parser, shell=shell)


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
    """Writes to whatever ``sys.stderr`` is when a record comes (a redirect made later still works),
    on a line of its own while a progress bar is drawn (through tqdm, which redraws the bar below)."""

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass

    def emit(self, record: logging.LogRecord) -> None:
        tqdm = getattr(sys.modules.get("tqdm"), "tqdm", None)
        if tqdm is None or not getattr(tqdm, "_instances", None):
            super().emit(record)
            return
        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:
            self.handleError(record)


class _WarnOnce(logging.Filter):
    """Lets each warning text through once per command: two pipelines of one run (bench's two
    configurations, a sweep's points) meeting the same model say the same thing."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno != logging.WARNING:
            return True
        text = record.getMessage()
        if text in self.seen:
            return False
        self.seen.add(text)
        return True


def configure_logging(verbose: int = 0, quiet: int = 0) -> int:
    """Map -v/-q to logging levels: hazviz's own messages at INFO by default, DEBUG with -v, WARNING
    with -q, ERROR with -qq; other libraries at WARNING unless -vv. Each warning prints once.
    Returns hazviz's level."""
    level = min(logging.ERROR, max(logging.DEBUG, logging.INFO + 10 * (quiet - verbose)))
    handler = _StderrHandler()
    handler.setFormatter(_Format(verbose > 0))
    handler.addFilter(_WarnOnce())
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


def _terminate_as_interrupt(main_pid: int):
    """A SIGTERM handler that stops the command as Ctrl-C does, so that its cleanup runs (an
    incomplete recording kept as NAME.partial.rrd, a staged dataset removed); a child process
    forked from this one dies of it as by default."""

    def handler(signum: int, frame) -> None:
        if os.getpid() != main_pid:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        raise KeyboardInterrupt

    return handler


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; the exit codes are documented in :mod:`hazviz.errors`."""
    command_line = argv is None  # the hazviz command itself, not a call from Python
    argv = join_slice_values(list(sys.argv[1:] if argv is None else argv))
    from hazviz.errors import INTERRUPTED_EXIT, USER_ERROR_EXIT, USER_ERRORS, user_message

    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        parser = build_parser()
        if command is not None and not any(a.startswith("--print-completion") for a in argv):
            from hazviz.params import did_you_mean

            parser.error(f"unknown command {command!r}{did_you_mean(command, COMMANDS, limit=1)}; "
                         f"choose from {', '.join(COMMANDS)}")
        args = parser.parse_args(argv or ["--help"])
        if args.print_completion is None:
            parser.error(f"a command is needed: choose from {', '.join(COMMANDS)}")
        try:
            print(completion_script(args.print_completion), end="")
        except USER_ERRORS as exc:
            print(f"hazviz: error: {user_message(exc)}", file=sys.stderr)
            return USER_ERROR_EXIT
        return 0
    parser = build_parser(only=command)
    args, extras = parser.parse_known_args(argv)
    if extras:  # said under the subcommand's usage, not the top level's
        parser.commands[command].error(unknown_arguments(extras, parser.commands[command]))  # type: ignore[attr-defined]
    args.verbose, args.quiet = getattr(args, "verbose", 0), getattr(args, "quiet", 0)
    configure_logging(args.verbose, args.quiet)

    if command_line and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate_as_interrupt(os.getpid()))
    try:
        code = int(_load(command)[1](args) or 0)
    except USER_ERRORS as exc:
        print(f"hazviz {command}: error: {user_message(exc)}", file=sys.stderr)
        code = USER_ERROR_EXIT
    except KeyboardInterrupt:
        print(f"hazviz {command}: interrupted", file=sys.stderr)
        code = INTERRUPTED_EXIT
    if command_line:  # a process of its own: a client stuck on a dead connection must not hold its exit
        from hazviz.net import exit_if_abandoned

        exit_if_abandoned(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
