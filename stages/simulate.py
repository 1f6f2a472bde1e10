"""DVC stage 'simulate': runs `lfo simulate` (lfo/pipeline/commands/simulate.py) directly, so its DVC deps are that
command's code, not lfo/pipeline/cli.py's."""
import sys

from lfo.pipeline.commands.simulate import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
