"""``python -m fieldsense``: the ``fieldsense`` command."""

import sys

from fieldsense.cli.main import main

sys.exit(main())
