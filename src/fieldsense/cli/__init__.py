"""The ``fieldsense`` command: the parser (``main``) and one module per subcommand.

:func:`run` is the command itself (the console script and ``python -m fieldsense``): it
imports the parser only once running, so a Ctrl-C at any moment of the start-up gives exit
status 130 and one line, as a Ctrl-C later does (:func:`fieldsense.cli.main.main`).
"""

import contextlib
import os
import signal
import sys


def run() -> None:
    """Run the ``fieldsense`` command with ``sys.argv`` and exit with its status."""
    try:
        from fieldsense.cli.main import main

        code = main()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # finished: a late Ctrl-C changes nothing
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("fieldsense: interrupted", file=sys.stderr)
        code = 130
    if code == 130:
        # Python ends a process whose Ctrl-C reached some C-level code (here: an extension
        # module interrupted while importing) by SIGINT whatever was caught; say 130 plainly.
        # Everything that cleans up has run: the with-blocks and finally clauses of the run.
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(130)
    sys.exit(code)
