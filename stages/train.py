"""DVC stages 'train_gt' and 'train_imm': run `lfo train --variant <gt|imm>` (see lfo/cli.py)."""
import sys

from lfo.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
