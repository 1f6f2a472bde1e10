"""DVC stage 'label': runs `lfo label` (see lfo/pipeline/cli.py)."""
import sys

from lfo.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["label", *sys.argv[1:]]))
