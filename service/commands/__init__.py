"""The ``imutrack`` subcommands, one module each: ``add_parser(subparsers)`` and its ``run(args)``."""
