"""The ``shadowqr`` command line: a thin dispatcher over one module per subcommand.

Exit codes (DESIGN.md): 0 done and met; 1 done but the target not met or the code not
read; 2 the input cannot be processed (one line on stderr, never a traceback).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sim.errors import ShadowQRError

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="shadowqr", description="QR codes carved as self-shadowing pockets.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=module.__doc__.strip().splitlines()[0], description=module.__doc__)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args._run(args)
    except ShadowQRError as exc:
        sys.stderr.write(f"shadowqr {args.command}: {exc}\n")
        return EXIT_BAD_INPUT
    except OSError as exc:  # a file that cannot be read or written: the user's to fix
        where = f" {exc.filename}" if exc.filename else ""
        sys.stderr.write(f"shadowqr {args.command}: cannot read or write{where}: {exc.strerror or exc}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write(f"shadowqr {args.command}: interrupted\n")
        return 130
    return EXIT_OK if code is None else int(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
