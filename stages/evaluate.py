"""DVC stage 'evaluate': runs `lfo evaluate` (lfo/pipeline/commands/evaluate.py) directly, so its DVC deps are that
command's code, not lfo/pipeline/cli.py's."""
import sys

from lfo.pipeline.commands.evaluate import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
