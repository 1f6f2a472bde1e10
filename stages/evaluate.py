"""DVC stage 'evaluate': runs `lfo evaluate` (see lfo/pipeline/cli.py)."""
import sys

from lfo.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["evaluate", *sys.argv[1:]]))
