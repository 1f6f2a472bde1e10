"""`lfo <command>` and the stage scripts run the same command module, which parses its
own options; `lfo --help` lists every command without importing any."""
import importlib
import subprocess
import sys

import pytest

from lfo.pipeline import cli

from .conftest import ROOT


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_the_listing_is_each_commands_own_help(name):
    module = importlib.import_module(f"lfo.pipeline.commands.{cli.COMMANDS[name][0]}")
    assert module.COMMAND.name == name and module.COMMAND.help == cli.COMMANDS[name][1]
    assert module.main == module.COMMAND.main


def _modules_after(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(sorted(m for m in sys.modules "
                          "if m.startswith('lfo.pipeline.commands.')))"], cwd=ROOT, capture_output=True, text=True,
                         env={"PATH": "/usr/bin", "PYTHONPATH": str(ROOT)})
    return eval(out.stdout.strip().splitlines()[-1])


def test_cli_imports_a_command_module_only_when_that_command_runs():
    listing = _modules_after("from lfo.pipeline.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n"
                             "    pass")
    assert listing == []
    one = _modules_after("from lfo.pipeline.cli import main\ntry:\n    main(['results', '--help'])\n"
                         "except SystemExit:\n    pass")
    assert one == ["lfo.pipeline.commands.results"]


@pytest.mark.parametrize("stage", ["simulate", "extract", "label", "validate", "train", "evaluate"])
def test_a_stage_script_is_its_lfo_command(stage):
    def help_of(cmd):
        env = {"COLUMNS": "100", "PATH": "/usr/bin", "PYTHONPATH": str(ROOT)}
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
        assert out.returncode == 0, out.stderr
        return out.stdout

    script = help_of([sys.executable, f"stages/{stage}.py", "--help"])
    assert script.startswith(f"usage: lfo {stage} ") and script == help_of(
        [sys.executable, "-m", "lfo.pipeline.cli", stage, "--help"])


def test_errors_keep_their_words_and_status(tmp_path, capsys):
    assert cli.main(["simulate", "--params", str(tmp_path / "none.yaml")]) == 2
    assert capsys.readouterr().err.startswith(f"lfo simulate: error: {tmp_path / 'none.yaml'}: cannot read")
    with pytest.raises(SystemExit) as exc:
        cli.main(["nope"])
    assert exc.value.code == 2 and "invalid choice: 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["train"])
    assert exc.value.code == 2 and "lfo train: error: the following arguments are required: --variant" in \
        capsys.readouterr().err
