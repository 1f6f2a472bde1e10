"""dvc.yaml's code deps are exactly each stage's import closure inside the package, and
the committed dvc.lock was made by the committed code (issue: stale caches)."""
import ast
import hashlib
import os
import re
import subprocess
from pathlib import Path

import pytest
import yaml

from .conftest import ROOT

PACKAGE = "lfo"


def _module_file(name: str) -> Path | None:
    parts = name.split(".")
    base = ROOT.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _imports(path: Path, module: str) -> set[str]:
    """Every module of the package that ``path`` imports (module level or inside
    functions), relative imports resolved; ``from pkg import name`` counts ``pkg.name``
    when that is a module."""
    tree = ast.parse(path.read_text())
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - (node.level - 1)]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            out.add(src)
            out |= {f"{src}.{a.name}" for a in node.names}
    return {m for m in out if (m == PACKAGE or m.startswith(PACKAGE + ".")) and _module_file(m)}


def _closure(start: list[str]) -> set[Path]:
    seen: set[str] = set()
    todo = list(start)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        # importing a.b.c runs a/__init__ and a/b/__init__ too
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += list(_imports(_module_file(m), m))
    return {_module_file(m).relative_to(ROOT) for m in seen}


def _command_modules() -> dict[str, str]:
    """lfo command name -> its module in lfo.pipeline.commands: cli.py's table, and each
    command module's own COMMAND (they must agree)."""
    import importlib

    from lfo.pipeline.cli import COMMANDS
    out = {name: f"lfo.pipeline.commands.{module}" for name, (module, _) in COMMANDS.items()}
    for name, module in out.items():
        assert importlib.import_module(module).COMMAND.name == name, module
    return out


def stage_module(script: str) -> str:
    """The command module a stage script runs: its ``from lfo.pipeline.commands.<name> import main``."""
    found = re.findall(r"^from (lfo\.pipeline\.commands\.[a-z_]+) import main$", (ROOT / script).read_text(), re.M)
    assert len(found) == 1, f"{script}: runs no command module's main (from lfo.pipeline.commands.<name> import main)"
    return found[0]


def _stages():
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def library_modules() -> set[Path]:
    """The project's own controller modules that params.yaml's controllers.library names
    (docs/controllers.md): every stage loads the params, which imports them."""
    from lfo.world.controllers import BUILTIN
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    entries = params.get("controllers", {}).get("library", [])
    return {Path(*e.split(".")).with_suffix(".py") for e in entries
            if e not in BUILTIN and (ROOT / Path(*e.split(".")).with_suffix(".py")).is_file()}


def needed_code(script: str) -> set[Path]:
    """A stage's code deps: its script, its command's import closure, the library's own modules."""
    return {Path(script)} | _closure([stage_module(script)]) | library_modules()


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_code_deps_are_the_import_closure(stage):
    spec = _stages()[stage]
    script = spec["cmd"].split()[1]
    module = stage_module(script)
    assert module in _command_modules().values(), f"{script}: {module} is not an lfo command (lfo/pipeline/cli.py)"
    needed = needed_code(script)
    deps = {Path(d) for d in spec["deps"] if str(d).endswith(".py")}
    missing, extra = sorted(map(str, needed - deps)), sorted(map(str, deps - needed))
    assert not missing, (f"dvc.yaml stage {stage}: deps miss {missing} (imported by its command; "
                         "python tests/fix_dvc_deps.py rewrites them)")
    assert not extra, f"dvc.yaml stage {stage}: deps list {extra}, which its command never imports"


@pytest.mark.parametrize("stage", sorted(_stages()))
def test_no_stage_runs_the_cli(stage):
    """A stage runs its command module alone: lfo/pipeline/cli.py (which knows every
    command) and the other commands are outside its import closure, so editing one
    command's options re-runs only its stage."""
    script = _stages()[stage]["cmd"].split()[1]
    module = stage_module(script)
    closure = {str(p) for p in _closure([module])}
    commands = {m.replace(".", "/") + ".py" for m in _command_modules().values()} - {module.replace(".", "/") + ".py"}
    assert "lfo/pipeline/cli.py" not in closure, f"{stage}: imports lfo/pipeline/cli.py"
    assert not closure & commands, f"{stage}: imports other commands {sorted(closure & commands)}"


def _tracked(path: str) -> bool:
    out = subprocess.run(["git", "ls-files", "--error-unmatch", path], cwd=ROOT, capture_output=True)
    return out.returncode == 0


def test_lock_was_made_by_the_committed_code():
    """Every code dependency's md5 in dvc.lock equals the file's: the committed results
    were produced by this code (re-run the stages after a change, commit dvc.lock)."""
    lock = yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"]
    assert set(lock) == set(_stages()), "dvc.lock lacks a stage of dvc.yaml: run dvc repro"
    stale = []
    for stage, entry in lock.items():
        for dep in entry["deps"]:
            p = dep["path"]
            if p.endswith(".py") and _tracked(p):
                md5 = hashlib.md5((ROOT / p).read_bytes()).hexdigest()
                if md5 != dep["md5"]:
                    stale.append(f"{stage}: {p}")
    assert not stale, f"dvc.lock was made by other code for {stale}: run dvc repro and commit dvc.lock"


def test_tracked_metrics_hold_no_wall_times():
    """Timings vary run to run; in a tracked metrics file they would dirty git after
    every `dvc repro` (they go to the untracked *timing.json and to MLflow)."""
    for spec in _stages().values():
        for entry in spec.get("metrics", []):
            path = ROOT / next(iter(entry))
            if path.is_file():
                assert "seconds" not in path.read_text(), f"{path.relative_to(ROOT)} holds a wall time"


def test_stage_scripts_run_their_own_checkouts_lfo(tmp_path):
    """A stage script imports the lfo beside it (a queued experiment's copy of the
    repository), not the installed one: else DVC would record this copy's code hashes for a
    run of another checkout's code."""
    import shutil
    import subprocess
    import sys
    shutil.copytree(ROOT / "lfo", tmp_path / "lfo", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "stages", tmp_path / "stages", ignore=shutil.ignore_patterns("__pycache__"))
    init = tmp_path / "lfo" / "__init__.py"
    init.write_text(init.read_text() + "\nprint('lfo from', __file__)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for script in sorted((tmp_path / "stages").glob("*.py")):
        out = subprocess.run([sys.executable, str(script), "--help"], cwd="/", env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        assert f"lfo from {init}" in out.stdout, (script.name, out.stdout[:300])
