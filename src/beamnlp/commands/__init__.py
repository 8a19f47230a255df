"""One module per ``beamnlp`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``."""
