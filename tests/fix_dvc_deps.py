"""Rewrite the code deps of every stage in dvc.yaml to its command's import closure
(the set tests/test_dvc_deps.py requires), keeping the data deps and the comments.

    python tests/fix_dvc_deps.py
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402

from tests import test_dvc_deps as t  # noqa: E402


def main() -> int:
    text = (ROOT / "dvc.yaml").read_text()
    stages = yaml.safe_load(text)["stages"]
    lines, out, i, stage = text.splitlines(keepends=True), [], 0, None
    while i < len(lines):
        line = lines[i]
        m = re.match(r"^  ([a-z_]+):\n$", line)
        stage = m.group(1) if m else stage
        out.append(line)
        i += 1
        if stage and line == "    deps:\n":
            block = []
            while i < len(lines) and lines[i].startswith("      "):
                block.append(lines[i])
                i += 1
            script = stages[stage]["cmd"].split()[1]
            out.append(f"      - {script}\n")
            out += [b for b in block if not re.match(r"^      - .*\.py\n$", b)]
            out += [f"      - {p}\n" for p in sorted(str(p) for p in t.needed_code(script) - {Path(script)})]
    (ROOT / "dvc.yaml").write_text("".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
