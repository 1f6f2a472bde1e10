"""DVC stage 'simulate': runs `lfo simulate` (see lfo/cli.py)."""
import sys

from lfo.cli import main

if __name__ == "__main__":
    sys.exit(main(["simulate", *sys.argv[1:]]))
