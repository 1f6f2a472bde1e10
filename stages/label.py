"""DVC stage 'label': runs `lfo label` (lfo/pipeline/commands/label.py) directly, so its DVC deps are that
command's code, not lfo/pipeline/cli.py's."""
import sys

from lfo.pipeline.commands.label import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
