"""Exceptions that the command line turns into one line of text: exit status 2 for bad input,
1 for an output that cannot be written."""


class InputError(ValueError):
    """Bad user input: a file, a column, a configuration key. The message names what and where."""


class OutputError(Exception):
    """An output that cannot be written (full disk, read-only folder, name too long, a path
    under a file, an HDF error): nothing was written. The message names the file and why."""
