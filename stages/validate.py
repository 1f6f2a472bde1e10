"""DVC stage 'validate': runs `lfo validate` (see lfo/pipeline/cli.py)."""
import sys

from lfo.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["validate", *sys.argv[1:]]))
