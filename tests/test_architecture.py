"""The package's shape (docs/architecture.md): no import cycles, no two modules of the
same name, the policy and controller names listed only by their registries, every file a
docstring cites exists.  Each check is planted-violation tested, so it can fail."""
import ast
import re
from pathlib import Path

import pytest

from lfo.world.controllers import CONTROLLERS
from lfo.world.policies import registry

from .conftest import ROOT
from .test_dvc_deps import _imports

PACKAGE = ROOT / "lfo"


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected group of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    """Imports at module level and inside functions alike."""
    mods = _modules()
    graph = {m: {d for d in _imports(p, m) if d != m and d in mods and not m.startswith(d + ".")}
             for m, p in mods.items()}
    assert import_cycles(graph) == []
    assert import_cycles({**graph, "lfo.world.controllers": graph["lfo.world.controllers"] | {"lfo.world.mission"}})


def test_no_two_modules_share_a_name():
    seen: dict[str, list[str]] = {}
    for m, p in _modules().items():
        if p.name != "__init__.py":
            seen.setdefault(p.stem, []).append(m)
    assert {k: v for k, v in seen.items() if len(v) > 1} == {}


def _literal_tables(tree: ast.AST, names: set[str]) -> list[tuple[int, list[str]]]:
    """Literal tuples, lists, sets and dict keys holding two or more of ``names``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            elts = node.elts
        elif isinstance(node, ast.Dict):
            elts = [k for k in node.keys if k is not None]
        else:
            continue
        hits = [e.value for e in elts if isinstance(e, ast.Constant) and e.value in names]
        if len(hits) >= 2:
            out.append((node.lineno, hits))
    return out


def _tables_outside(names: set[str], allowed: tuple[str, ...]) -> dict[str, list]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        rel = str(p.relative_to(ROOT))
        if rel.startswith(allowed):
            continue
        found = _literal_tables(ast.parse(p.read_text()), names)
        if found:
            out[rel] = found
    return out


def test_policy_names_are_listed_only_by_the_registry():
    names = set(registry())
    assert _tables_outside(names, ("lfo/world/policies.py",)) == {}
    assert _literal_tables(ast.parse('PRETTY = {"expert": "F", "phi_imm": "Phi_IMM"}'), names)  # it can fail


def test_controller_names_are_listed_only_by_the_library():
    names = set(CONTROLLERS)
    # the library's modules, and config.DEFAULT_LIBRARY (the default of controllers.library)
    allowed = ("lfo/world/controllers/", "lfo/config.py")
    assert _tables_outside(names, allowed) == {}
    assert _literal_tables(ast.parse('X = ("wedge", "star")'), names)


_CITED = re.compile(r"\b((?:docs|lfo|tests|benchmarks|stages|foxglove|sweeps)/[A-Za-z0-9_./-]+\.(?:md|py|json|yaml))")


def cited_but_missing(text: str) -> list[str]:
    return sorted({c for c in _CITED.findall(text) if not (ROOT / c).exists()} |
                  ({"DESIGN.md"} if "DESIGN.md" in text else set()))  # the spec outside the repository


@pytest.mark.parametrize("folder", ["lfo", "benchmarks", "stages", "docs", "README.md"])
def test_every_cited_file_exists(folder):
    """Docstrings, comments and docs cite files of the repository only."""
    missing = {}
    for p in sorted((ROOT / folder).rglob("*")) if (ROOT / folder).is_dir() else [ROOT / folder]:
        if p.suffix in (".py", ".md") and p.is_file():
            bad = cited_but_missing(p.read_text())
            if bad:
                missing[str(p.relative_to(ROOT))] = bad
    assert missing == {}
    assert cited_but_missing("see docs/nowhere.md and ../shared/DESIGN.md") == ["DESIGN.md", "docs/nowhere.md"]


def test_the_catalogs_variants_are_the_learned_policies():
    from lfo.io import catalog
    from lfo.world.policies import learned
    assert tuple(e.variant for e in learned()) == catalog.VARIANTS
