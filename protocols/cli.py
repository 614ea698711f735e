"""The ``shadowqr`` command line: a thin dispatcher over one module per subcommand.

Exit codes (DESIGN.md): 0 done and met; 1 done but the target not met or the code not
read; 2 the input cannot be processed (one line on stderr, never a traceback); 130 or 143
when interrupted by SIGINT or SIGTERM (one line; no partial output set is left behind).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from protocols.commands.options import join_negative_values
from sim.errors import ShadowQRError
from sim.interrupts import Interrupted, handle_signals
from sim.versions import tool_version

__all__ = ["main", "COMMANDS"]

#: subcommand name -> module in ``protocols.commands`` with ``add_arguments`` and ``run``.
COMMANDS = {
    "carve": "protocols.commands.carve",
    "demo": "protocols.commands.demo",
    "render": "protocols.commands.render",
    "validate": "protocols.commands.validate",
    "study": "protocols.commands.study",
    "batch": "protocols.commands.batch",
    "plate": "protocols.commands.plate",
    "calibrate": "protocols.commands.calibrate",
    "profile": "protocols.commands.profile",
    "conditions": "protocols.commands.conditions",
}

EXIT_OK, EXIT_NOT_MET, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(EXIT_BAD_INPUT)


def plain_text(doc: str) -> str:
    """A docstring as --help shows it: reST markup (double backticks, roles) as plain text."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc)
    return re.sub(r"``([^`]+)``", r"\1", text)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="shadowqr", description="QR codes carved as self-shadowing pockets.")
    parser.add_argument("--version", action="version", version=f"shadowqr {tool_version()}",
                        help="print the shadowqr version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        doc = plain_text(module.__doc__)
        cmd = sub.add_parser(name, help=doc.strip().splitlines()[0], description=doc,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    parser = build_parser()
    process = argv is None  # the process's own command line (not a call from Python)
    argv = join_negative_values(sys.argv[1:] if process else argv, parser)
    try:
        # as a process: a signal after the run is ignored, the outputs are written and it only exits
        with handle_signals(ignore_after=process):
            return _run(parser.parse_args(argv))
    except Interrupted as exc:  # while parsing, or as the handlers are put back
        sys.stderr.write(f"shadowqr: interrupted by {exc.signal_name}\n")
        return exc.exit_code


def _run(args: argparse.Namespace) -> int:
    try:
        code = args._run(args)
    except ShadowQRError as exc:
        sys.stderr.write(f"shadowqr {args.command}: {exc}\n")
        return EXIT_BAD_INPUT
    except OSError as exc:  # a file that cannot be read or written: the user's to fix
        where = f" {exc.filename}" if exc.filename else ""
        sys.stderr.write(f"shadowqr {args.command}: cannot read or write{where}: {exc.strerror or exc}; "
                         "check the path and its permissions\n")
        return EXIT_BAD_INPUT
    except Interrupted as exc:
        what = f": {exc.what}" if exc.what else ""
        sys.stderr.write(f"shadowqr {args.command}: interrupted by {exc.signal_name}{what}\n")
        return exc.exit_code
    except KeyboardInterrupt:
        sys.stderr.write(f"shadowqr {args.command}: interrupted by SIGINT\n")
        return 130
    return EXIT_OK if code is None else int(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
