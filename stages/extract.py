"""DVC stage 'extract': runs `lfo extract` (see lfo/cli.py)."""
import sys

from lfo.cli import main

if __name__ == "__main__":
    sys.exit(main(["extract", *sys.argv[1:]]))
