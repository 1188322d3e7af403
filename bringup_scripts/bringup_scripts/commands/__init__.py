"""The ``pkm`` subcommands, one module each (the command layer).

Every command module has ``NAME``, ``HELP`` (the line in ``pkm --help``), ``PARSER`` (keyword
arguments of its sub-parser: description, epilog, formatter), ``add_arguments(parser)`` and
``run(args) -> int`` (the exit status). :mod:`bringup_scripts.cli` lists them and dispatches;
:mod:`.common` holds the options and output helpers they share. No library (graph/, studies/,
reports/, ... below) imports a command module. A command module imports its libraries
inside ``run`` so that ``pkm --help`` stays fast (no scipy, numba or rclpy).
"""
