"""DVC stage 'extract': runs `lfo extract` (lfo/pipeline/commands/extract.py) directly, so its DVC deps are that
command's code, not lfo/pipeline/cli.py's."""
import sys

from lfo.pipeline.commands.extract import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
