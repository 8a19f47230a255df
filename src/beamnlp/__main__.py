"""``python -m beamnlp ...``: the same as the ``beamnlp`` command."""
from .cli import console

console()
