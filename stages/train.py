"""DVC stages train_gt, train_imm and train_imm_smoothed: run `lfo train --variant <gt|imm|imm_smoothed>`
(lfo/pipeline/commands/train.py) directly, so their DVC deps are that command's code, not lfo/pipeline/cli.py's."""
import sys

from lfo.pipeline.commands.train import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
