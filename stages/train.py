"""DVC stages train_gt, train_imm and train_imm_smoothed: run `lfo train --variant <gt|imm|imm_smoothed>`
(lfo/pipeline/commands/train.py) directly, so their DVC deps are that command's code, not lfo/pipeline/cli.py's."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's lfo (a queued
# experiment's copy too), not whichever lfo is installed: the code DVC hashed is the code run
from lfo.pipeline.commands.train import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
