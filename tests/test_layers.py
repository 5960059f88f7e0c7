"""The runtime side of the loop does not depend on training or evaluation code.

``perception/`` (the runtime networks), ``estimation/`` (initialization and
tracking), ``interaction/`` (grasps, pushes, planning) and ``collect/`` (the
collection loop) are what a robot runs; they load networks from checkpoint files and must not
import ``selfpose.train`` (training loops, profiles), ``selfpose.evaluate``
(scores against ground truth) or the CLI. Checked statically over every module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "selfpose"
RUNTIME = ("perception", "estimation", "interaction", "collect")
FORBIDDEN = ("selfpose.train", "selfpose.evaluate", "selfpose.cli")


def forbidden_imports(source: str) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(source)):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
        out += [n for n in names if any(n == f or n.startswith(f + ".") for f in FORBIDDEN)]
    return out


def test_runtime_modules_import_no_training_evaluation_or_cli_code():
    files = [p for d in RUNTIME for p in sorted((SRC / d).rglob("*.py"))]
    assert len(files) >= 10
    bad = {str(p.relative_to(SRC)): forbidden_imports(p.read_text()) for p in files}
    assert {k: v for k, v in bad.items() if v} == {}


@pytest.mark.parametrize("source", ["from selfpose.train.profiles import get_profile", "import selfpose.evaluate.pose_error", "def f():\n    from selfpose.cli.common import UserError\n"])
def test_the_check_can_fail(source):
    assert forbidden_imports(source)
