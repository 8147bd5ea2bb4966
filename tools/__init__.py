"""The ``p3dx`` command line: ``cli.py`` dispatches to one module per subcommand."""
