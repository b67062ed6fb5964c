"""The ``fieldsense`` command: the parser (``main``) and one module per subcommand."""
