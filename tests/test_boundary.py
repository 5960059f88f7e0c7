"""The boundary between system and world: no pipeline module may import or receive ground truth.

What counts as what (paths under ``src/selfpose``):

- world internals: ``world/`` (the simulated cell, its oracle, its tour tools);
- evaluation: ``evaluate/`` (scores the pipeline against the oracle);
- harness: ``cli/`` (wires a world to the pipeline; may build a world, never
  touch its oracle);
- the pipeline: every other module (perception, estimation, interaction,
  collect, data, train, objects, render, interfaces, ...).

The checks are static (Python's ``ast`` over every module), so they hold for
code paths no test runs. Rules:

1. Outside world and evaluation, nothing imports ``selfpose.world.oracle`` or
   any of its names, and no identifier (variable, attribute, parameter,
   function) mentions the oracle. That catches ``world.oracle`` and a parameter
   named ``oracle`` as well as the import.
2. The pipeline imports nothing from ``selfpose.world`` except its errors: it
   can neither build a world (``make_world`` hands out the oracle) nor reach a
   scene, and it refers to no world class by name.
3. No pipeline function takes a parameter annotated with a ground-truth or
   world type.
4. ``selfpose.interfaces`` depends on no simulator, so a real robot can implement it.

A determined author could still defeat a static check (``getattr`` with a
computed string); the checks make the ordinary ways fail loudly. The
``test_checker_*`` tests prove that each rule can fail.
"""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "selfpose"

GROUND_TRUTH_NAMES = {"Oracle", "FrameTruth", "ObjectIdentity", "CaptureRecord"}
WORLD_NAMES = {"SimWorld", "make_world", "Scene", "SimRobot", "SimCamera", "SimWorkspace"} | GROUND_TRUTH_NAMES
ORACLE_WORD = re.compile(r"oracle", re.IGNORECASE)
ORACLE_MODULE = "selfpose.world.oracle"
#: what ``from selfpose.world import ...`` may bring into the pipeline: the errors, to catch them
PIPELINE_MAY_IMPORT = {"errors", "WorldError", "UnknownObject", "UnreachablePose", "WorkspaceFull"}


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def role(module: str) -> str:
    parts = module.split(".")
    sub = parts[1] if len(parts) > 1 else ""
    return {"world": "world", "evaluate": "evaluation", "cli": "harness"}.get(sub, "pipeline")


def imported_modules(tree: ast.AST, module: str) -> list[tuple[str, str | None, int]]:
    """(absolute module, imported name or None, line) for every import in ``tree``."""
    out = []
    parts = module.split(".")
    package = parts if _is_package(module) else parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out += [(mod, a.name, node.lineno) for a in node.names]
    return out


def _is_package(module: str) -> bool:
    return (SRC.parent.joinpath(*module.split(".")) / "__init__.py").is_file()


def identifiers(tree: ast.AST):
    """(identifier, line) of every name a module defines or uses."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            yield node.id, node.lineno
        elif isinstance(node, ast.Attribute):
            yield node.attr, node.lineno
        elif isinstance(node, ast.arg):
            yield node.arg, node.lineno
        elif isinstance(node, ast.keyword) and node.arg:
            yield node.arg, getattr(node, "lineno", 0)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            yield node.name, node.lineno
        elif isinstance(node, ast.alias):
            yield (node.asname or node.name).split(".")[-1], getattr(node, "lineno", 0)


def violations(source: str, module: str) -> list[str]:
    """Every boundary rule ``source`` (the text of ``module``) breaks, as readable lines."""
    tree = ast.parse(source)
    r = role(module)
    found = []
    if r in ("world", "evaluation"):
        return found
    for mod, name, line in imported_modules(tree, module):
        full = f"{mod}.{name}" if name else mod
        if full == ORACLE_MODULE or full.startswith(ORACLE_MODULE + ".") or mod == ORACLE_MODULE:
            found.append(f"{module}:{line} imports {full}")
        if name in GROUND_TRUTH_NAMES:
            found.append(f"{module}:{line} imports the ground-truth name {name} from {mod}")
        if r == "pipeline" and (mod == "selfpose.world" or mod.startswith("selfpose.world.")):
            allowed = mod == "selfpose.world.errors" or (mod == "selfpose.world" and name in PIPELINE_MAY_IMPORT)
            if not allowed:
                found.append(f"{module}:{line} (pipeline) imports {full}; only selfpose.world.errors is allowed")
    for ident, line in identifiers(tree):
        if ORACLE_WORD.search(ident):
            found.append(f"{module}:{line} uses the identifier {ident!r}")
        if r == "pipeline" and ident in WORLD_NAMES:
            found.append(f"{module}:{line} (pipeline) refers to the world's {ident}")
    if r == "pipeline":
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                for arg in a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x]:
                    if arg.annotation is None:
                        continue
                    text = ast.unparse(arg.annotation)
                    bad = [n for n in WORLD_NAMES if re.search(rf"\b{n}\b", text)]
                    if bad:
                        found.append(f"{module}:{node.lineno} {node.name}({arg.arg}: {text}) takes {bad[0]}")
    return found


def all_modules() -> list[tuple[Path, str]]:
    return [(p, module_name(p)) for p in sorted(SRC.rglob("*.py"))]


# -- the rules, over the real code ------------------------------------------------------------

def test_there_is_code_to_check():
    mods = {m for _, m in all_modules()}
    assert "selfpose.world.oracle" in mods and "selfpose.interfaces" in mods
    assert sum(role(m) == "pipeline" for m in mods) >= 5


def test_no_module_outside_world_and_evaluation_touches_ground_truth():
    problems = []
    for path, module in all_modules():
        problems += violations(path.read_text(), module)
    assert not problems, "ground truth leaks across the boundary:\n" + "\n".join(problems)


def test_interfaces_depend_on_no_simulator():
    tree = ast.parse((SRC / "interfaces.py").read_text())
    mods = {m for m, _, _ in imported_modules(tree, "selfpose.interfaces")}
    assert not [m for m in mods if m.split(".")[0] in ("pybullet", "pybullet_data")]
    assert not [m for m in mods if m.startswith("selfpose.") and m != "selfpose.geometry"]


def test_frames_carry_no_ground_truth():
    from selfpose.interfaces import Frame

    fields = {f.name for f in dataclasses.fields(Frame)}
    assert fields == {"rgb", "depth", "K", "T_base_cam", "timestamp", "joint_positions", "frame_id"}


def test_the_oracle_and_the_world_factory_live_in_the_world():
    from selfpose.world import factory, oracle

    assert oracle.Oracle.__module__ == "selfpose.world.oracle"
    assert factory.make_world.__module__ == "selfpose.world.factory"


#: what the simulated world may import from selfpose: the system's shared foundations, never the pipeline's stages
WORLD_MAY_IMPORT = ("selfpose.world", "selfpose.interfaces", "selfpose.geometry", "selfpose.rotations", "selfpose.viewsphere", "selfpose.cache",
                    "selfpose.objects", "selfpose.data.frame_files")


def world_pipeline_imports(source: str, module: str) -> list[str]:
    """Imports of pipeline stages (collect, estimation, perception, ...) by a world module: the world stands below the system."""
    out = []
    for mod, _, line in imported_modules(ast.parse(source), module):
        if mod.startswith("selfpose") and not any(mod == m or mod.startswith(m + ".") for m in WORLD_MAY_IMPORT):
            out.append(f"{module}:{line} imports {mod}")
    return out


def test_the_simulated_world_imports_no_pipeline_code():
    bad = [v for path, module in all_modules() if role(module) == "world" for v in world_pipeline_imports(path.read_text(), module)]
    assert not bad, "\n".join(bad)
    assert world_pipeline_imports("from selfpose.collect.waypoints import DEFAULT_POLICY\n", "selfpose.world.tour")  # the check can fail


# -- the checker can fail ----------------------------------------------------------------------

@pytest.mark.parametrize("source", [
    "from selfpose.world.oracle import Oracle\n",
    "import selfpose.world.oracle\n",
    "from selfpose.world import oracle\n",
    "from ..world.oracle import FrameTruth\n",
    "def f(world):\n    return world.oracle\n",
    "def track(frames, oracle=None):\n    pass\n",
])
def test_checker_flags_oracle_access_in_the_pipeline_and_harness(source):
    assert violations(source, "selfpose.perception.detector")
    assert violations(source, "selfpose.cli.collect")


@pytest.mark.parametrize("source", [
    "from selfpose.world import make_world\n",
    "from selfpose.world.scene import Scene\n",
    "from selfpose.world.camera import SimCamera\n",
    "def f(w: 'SimWorld'):\n    pass\n",
    "def f(truth: dict[int, FrameTruth]):\n    pass\n",
])
def test_checker_flags_world_access_in_the_pipeline(source):
    assert violations(source, "selfpose.estimation.tracking")


@pytest.mark.parametrize("source", [
    "from selfpose.world.errors import WorldError\n",
    "from selfpose.interfaces import Camera, Frame, Robot\n",
    "def track(camera: Camera, robot: Robot):\n    return camera.capture()\n",
])
def test_checker_allows_the_interfaces(source):
    assert not violations(source, "selfpose.estimation.tracking")


def test_checker_lets_the_harness_build_a_world_and_evaluation_read_the_truth():
    harness = "from selfpose.world import make_world\nw = make_world()\nrun(w.robot, w.camera, w.workspace)\n"
    assert not violations(harness, "selfpose.cli.collect")
    assert not violations("from selfpose.world.oracle import Oracle\n", "selfpose.evaluate.labels")
