"""The ``outrider`` command: one module per subcommand."""
