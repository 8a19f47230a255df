"""``python -m beamnlp ...``: the same as the ``beamnlp`` command."""
from .cli import console

if __name__ == "__main__":
    console()
