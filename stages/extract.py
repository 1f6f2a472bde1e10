"""DVC stage 'extract': runs `lfo extract` (see lfo/pipeline/cli.py)."""
import sys

from lfo.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["extract", *sys.argv[1:]]))
