"""``python -m beamnlp ...``: the same as the ``beamnlp`` command."""
import sys

from .cli import main

sys.exit(main())
