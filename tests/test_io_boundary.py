"""IO only in lfo/io (docs/pipeline.md): every module of lfo outside it, parsed with
``ast``, makes no file call (open, read/write of a path, np.save/load, json.dump,
os.replace, mkdir, shutil, tempfile, ...); and the pipeline's code names no path of its
own (lfo/io/catalog.py has them all)."""
import ast
from pathlib import Path

import pytest

from .conftest import ROOT

PACKAGE = ROOT / "lfo"
#: module -> functions of it that touch files
MODULE_CALLS = {
    "os": {"replace", "rename", "renames", "remove", "unlink", "rmdir", "removedirs", "makedirs", "mkdir", "chmod",
           "open", "fdopen", "link", "symlink", "truncate"},
    "shutil": None, "tempfile": None, "pickle": {"dump", "load"},  # None: every function
    "np": {"save", "savez", "savez_compressed", "load", "savetxt", "loadtxt", "genfromtxt", "fromfile", "memmap"},
    "numpy": {"save", "savez", "savez_compressed", "load", "savetxt", "loadtxt", "genfromtxt", "fromfile", "memmap"},
    "json": {"dump", "load"}, "torch": {"save", "load"}, "zipfile": {"ZipFile"},
    "pq": {"write_table", "read_table", "ParquetWriter", "ParquetFile", "read_schema"},
}
#: methods that touch files whatever they are called on (a Path, a DataFrame, a figure, ...)
METHODS = {"write_text", "write_bytes", "read_text", "read_bytes", "to_parquet", "to_csv", "to_json", "mkdir",
           "unlink", "rmdir", "touch", "savefig", "save", "tofile", "open", "rename", "symlink_to", "hardlink_to",
           "chmod"}
BUILTINS = {"open"}


def _io_modules(tree) -> set[str]:
    """Names bound to lfo/io modules (``from ..io import files``): calling them is the point."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[-1] == "io" and \
                (node.level or (node.module or "").startswith("lfo")):
            names |= {a.asname or a.name for a in node.names}
    return names


def file_calls(source: str) -> list[tuple[int, str]]:
    """(line, call) of every file call in ``source`` (calls of lfo/io's functions aside)."""
    tree = ast.parse(source)
    io_modules = _io_modules(tree)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id in BUILTINS:
            found.append((node.lineno, f"{f.id}("))
        elif isinstance(f, ast.Attribute):
            owner = f.value.id if isinstance(f.value, ast.Name) else None
            if owner in io_modules:
                continue
            if owner in MODULE_CALLS and (MODULE_CALLS[owner] is None or f.attr in MODULE_CALLS[owner]):
                found.append((node.lineno, f"{owner}.{f.attr}("))
            elif f.attr in METHODS:
                found.append((node.lineno, f".{f.attr}("))
    return found


def _outside_io():
    return sorted(p for p in PACKAGE.rglob("*.py") if PACKAGE / "io" not in p.parents)


def test_no_module_outside_lfo_io_touches_files():
    bad = [f"{p.relative_to(ROOT)}:{line}: {call}" for p in _outside_io() for line, call in file_calls(p.read_text())]
    assert not bad, "file IO outside lfo/io (move it into an lfo/io module):\n" + "\n".join(bad)


def test_the_check_catches_a_planted_call():
    planted = """
import json, os, shutil, tempfile, numpy as np
from pathlib import Path
from ..io import files
def f(path, arr, fig, df, anim):
    with open(path) as fh: json.load(fh)
    json.dump({}, fh)
    Path(path).write_text("x"); Path(path).read_bytes(); Path(path).parent.mkdir(parents=True)
    np.save(path, arr); np.savez(path, a=arr); np.load(path)
    os.replace(path, path); shutil.rmtree(path); tempfile.mkdtemp()
    df.to_parquet(path); fig.savefig(path); anim.save(path)
    json.dumps({}); np.asarray(arr); "a/b".replace("/", "."); os.environ.get("X")  # not IO
    files.read_text(path)  # lfo/io's own function: not flagged
"""
    calls = [c for _, c in file_calls(planted)]
    assert calls.count("open(") == 1 and {"open(", "json.load(", "json.dump(", ".write_text(", ".read_bytes(", ".mkdir(",
                                          "np.save(", "np.savez(", "np.load(", "os.replace(", "shutil.rmtree(",
                                          "tempfile.mkdtemp(", ".to_parquet(", ".savefig(", ".save("} == set(calls)
    assert len(calls) == 15


def test_module_names_are_unique_across_lfos_folders():
    """No module is named like a module of another folder (lfo/io/policy_file.py, not
    lfo/io/policies.py beside lfo/world/policies.py)."""
    names: dict[str, list[str]] = {}
    for p in PACKAGE.rglob("*.py"):
        if p.name != "__init__.py":
            names.setdefault(p.stem, []).append(str(p.relative_to(ROOT)))
    assert not {k: v for k, v in names.items() if len(v) > 1}


PATH_SUFFIXES = (".json", ".yaml", ".yml", ".png", ".gif", ".parquet", ".mcap", ".npz", ".npy", ".pt", ".csv", ".md")
PATH_PREFIXES = ("data/", "reports/", "sweeps/", "stages/")
PROSE = ("help", "description", "metavar")  # argparse's words, not paths


def _is_prose(node, parents) -> bool:
    """A docstring, an argparse help/description/metavar, or a piece of an f-string with
    words (a sentence naming a path)."""
    parent = parents.get(node)
    if isinstance(parent, ast.Expr) and isinstance(parents.get(parent), (ast.Module, ast.FunctionDef, ast.ClassDef,
                                                                        ast.AsyncFunctionDef)):
        return True
    if isinstance(parent, ast.JoinedStr):
        if any(isinstance(v, ast.Constant) and " " in v.value for v in parent.values):
            return True
        parent = parents.get(parent)
    return isinstance(parent, ast.keyword) and parent.arg in PROSE


def path_literals(source: str) -> list[tuple[int, str]]:
    """(line, text) of every string constant in ``source`` that is a path (not prose)."""
    tree = ast.parse(source)
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and not _is_prose(node, parents):
            text = node.value
            if " " not in text and (text.startswith(PATH_PREFIXES) or text.endswith(PATH_SUFFIXES)):
                out.append((node.lineno, text))
    return sorted(out)


@pytest.mark.parametrize("path", sorted((PACKAGE / "pipeline").rglob("*.py")), ids=lambda p: p.name)
def test_the_pipeline_names_no_path_of_its_own(path):
    bad = path_literals(path.read_text())
    assert not bad, f"{path.relative_to(ROOT)}: path literals {bad} (define them in lfo/io/catalog.py)"


def test_the_path_check_catches_a_planted_literal():
    found = path_literals('"""reports/x.json in a docstring"""\nA = "reports/label/metrics.json"\n'
                          'B = f"{A}/timing.json"\nC = "a sentence naming params.yaml"\nD = "params.yaml"\n'
                          'E = f"a sentence naming {A}/*.mcap"\np.add_argument("x", metavar="OUT.mcap")\n')
    assert [t for _, t in found] == ["reports/label/metrics.json", "/timing.json", "params.yaml"]
