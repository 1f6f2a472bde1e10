"""DVC stage 'label': runs `lfo label` (see lfo/cli.py)."""
import sys

from lfo.cli import main

if __name__ == "__main__":
    sys.exit(main(["label", *sys.argv[1:]]))
