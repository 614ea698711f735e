"""One module per ``shadowqr`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``."""
