"""The ``hazviz`` command: one thin subcommand per job.

Each subcommand lives in its own module, which exposes ``configure(parser)`` and ``main(args)``.
Modules are imported only when their subcommand runs, so ``hazviz --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("hazviz.data.info", "validate a dataset, bag or other source and print what it holds"),
    "import": ("hazviz.data.import_source", "convert a bag, TUM sequence or other source to the dataset folder layout"),
    "synth": ("hazviz.data.synth.cli", "generate a synthetic RGB-D hazmat dataset"),
    "run": ("hazviz.viz.run", "run the pipeline over frames and record every stage to rerun"),
    "demo": ("hazviz.viz.run", "record the bundled sample with the shipped model to recordings/demo.rrd"),
    "app": ("hazviz.viz.app", "live tuning app: viser panel + rerun viewer"),
    "eval": ("hazviz.eval.cli", "COCO evaluation: baseline vs. baseline-tiled vs. rectified"),
    "sweep": ("hazviz.eval.cli", "evaluate a parameter grid"),
    "export": ("hazviz.export", "PNG stills, an MP4 and eval plots for slides, drawn without a viewer"),
    "bench": ("hazviz.bench", "per-stage timings vs. the paper-faithful configuration"),
    "train": ("hazviz.training.train", "train the canonical-view detector (needs the [train] extra)"),
}


def _load(name: str):
    module = importlib.import_module(COMMANDS[name][0])
    configure = getattr(module, f"configure_{name}", None) or module.configure
    main = getattr(module, f"main_{name}", None) or module.main
    return configure, main


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hazviz", description="Plane-rectified hazmat sign detection, visualised.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == only:
            _load(name)[0](p)
    return parser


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
    argv = join_slice_values(list(sys.argv[1:] if argv is None else argv))
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        build_parser().parse_args(argv or ["--help"])
        return 2
    args = build_parser(only=command).parse_args(argv)
    from hazviz.errors import INTERRUPTED_EXIT, USER_ERROR_EXIT, USER_ERRORS, user_message

    try:
        return int(_load(command)[1](args) or 0)
    except USER_ERRORS as exc:
        print(f"hazviz {command}: error: {user_message(exc)}", file=sys.stderr)
        return USER_ERROR_EXIT
    except KeyboardInterrupt:
        print(f"hazviz {command}: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT


if __name__ == "__main__":
    sys.exit(main())
