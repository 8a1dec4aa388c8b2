"""The ``formation`` command: parse arguments, call one function, map errors to exit codes.

Each subcommand lives in its own module exposing ``configure(parser)`` and
``execute(args) -> int``; modules import their heavy dependencies inside ``execute`` so
``formation --help`` stays fast.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
import threading
import traceback

from formation import __version__
from formation.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, FormationError

# subcommand -> (module, one-line help). Order is the order shown in --help.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("formation.commands.run", "fly a scenario and write an MCAP log"),
    "validate": ("formation.commands.validate", "check a scenario file without flying it"),
    "schema": ("formation.commands.schema",
               "print the scenario files' JSON Schema (an editor's completion and checks)"),
    "envelope": ("formation.envelope", "compute and print an airframe's flight envelope"),
    "steps": ("formation.stepresponse", "inner-loop step responses of an airframe"),
    "solve": ("formation.decpomdp.cli", "solve a Dec-POMDP model and write a policy file"),
    "repair": ("formation.repair", "recover a killed or damaged run's MCAP log into an indexed file"),
    "plot": ("formation.plot",
             "draw the dissertation's figures from an MCAP log, or a sweep's runs"),
    "tune": ("formation.tune", "standard manoeuvres of an airframe; --auto searches its gains"),
    "sweep": ("formation.sweep", "fly a scenario over seeds and --set grids, locally or on Ray"),
    "fly": ("formation.mavlink.fly",
            "fly a scenario's outer loop against MAVLink aircraft (companion computer)"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation", description="JSBSim co-simulation of fixed-wing UAV "
                     "formations with a hybrid PID / Dec-POMDP outer loop.")
    # The version a log records (provenance's formation_version); pyproject takes its own
    # from the same attribute, so the installed metadata says the same.
    parser.add_argument("--version", action="version", version=f"formation {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.configure(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    from formation.signals import sigterm_as_ctrl_c
    from formation.streams import guard_standard_streams

    # a reader that leaves (`| head`) must not end the work half done (formation.streams)
    guard_standard_streams()
    with sigterm_as_ctrl_c():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    try:
        # the subcommands' modules are imported here: a Ctrl-C then was a traceback
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        print("formation: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    before = threading.enumerate()
    try:
        code = _execute(args)
    except SystemExit as exc:
        if _lingering(args.command, before):
            _exit_now(exc.code if isinstance(exc.code, int) else 1)
        raise
    except BaseException:
        if _lingering(args.command, before):
            traceback.print_exc()
            _exit_now(1)
        raise
    if _lingering(args.command, before):
        _exit_now(code)
    return code


def _lingering(command: str, before: list[threading.Thread]) -> bool:
    from formation.control.plugin import say_lingering_threads

    return say_lingering_threads(before, f"formation {command}:", "the command ended")


def _exit_now(code: int) -> None:
    from formation.control.plugin import exit_leaving_threads

    exit_leaving_threads(code)


def _execute(args: argparse.Namespace) -> int:
    try:
        return int(args._module.execute(args))
    except FormationError as exc:
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"formation {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # A pipe other than the guarded standard streams (formation.streams) broke. (Listed
        # after OSError, its base, this never ran: a traceback.)
        _drop_stdout()
        return 1
    except OSError as exc:
        # A path argument no file system takes fails in whichever stat() meets it first
        # (every command checks its paths differently); it is bad input, not a crash.
        if exc.errno == errno.ENAMETOOLONG:
            print(f"formation {args.command}: {exc.filename}: {exc.strerror}",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        # a full disk (or stdout on one), a file size limit, a failing device
        if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO):
            where = f" {exc.filename}" if exc.filename else ""
            print(f"formation {args.command}: cannot write{where}: {exc.strerror}",
                  file=sys.stderr)
            _drop_stdout()
            return 1
        raise


def _drop_stdout() -> None:
    """Point stdout at /dev/null: what it still buffers cannot be written either, and Python's
    exit would print a second error flushing it."""
    from formation.streams import point_at_devnull

    point_at_devnull(sys.stdout)


if __name__ == "__main__":
    raise SystemExit(main())
