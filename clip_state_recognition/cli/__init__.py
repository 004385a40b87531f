"""The offline command-line tool ``clip-state``: one module per subcommand."""
