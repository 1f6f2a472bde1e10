"""DVC stages train_gt, train_imm and train_imm_smoothed: run `lfo train --variant <gt|imm|imm_smoothed>`
(see lfo/pipeline/cli.py)."""
import sys

from lfo.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
