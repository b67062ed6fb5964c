"""``python -m fieldsense``: the ``fieldsense`` command."""

from fieldsense.cli import run

run()
