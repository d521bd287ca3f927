import sys

from .app.cli import console

sys.exit(console())
