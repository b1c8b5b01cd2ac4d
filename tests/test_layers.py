"""The import contract: layers import one way (drivers at the bottom, commands on top).

    commands   ehs_bench.cli, sweep, reproduce, replay, rerun, export, configdoc
    assembly   ehs_bench.config, .plan, .bench: files into typed config, a run planned and assembled
               (.settings: the command line's dotted config keys applied to the files;
               .identify: the simulated plant fitted to a log)
               (.benchmark: the bench's speed, beside a bare plant + controller loop)
               (the rig file's `simulation:` and the experiment's `faults:` are sim_target's types;
               the simulated target is built here and nowhere else in the bench)
    runtime    the loop, supervisor, recorder, controllers, observers, references, metrics, ...
    sim_target the plant and the device twins: drivers and the core only, never the runtime
    core       ehs_bench.core: plant model, config-file loading, numerics
    drivers    wire format, codecs, device clients: nothing of ours

Checked on the import graph grimp builds (import-linter's engine), so an indirect route counts
as the direct imports that make it up; and no import of ours inside a function (an import placed
there to dodge a cycle hides a wrong direction from this check).
"""

from __future__ import annotations

import ast
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ehs_bench", "drivers", "sim_target")
COMMANDS = ("cli", "sweep", "reproduce", "replay", "rerun", "export", "configdoc")
ASSEMBLY = ("config", "plan", "bench", "benchmark", "settings", "identify")
# who may import whom, directly (a layer may always import itself)
MAY_IMPORT = {
    "drivers": set(),
    "core": {"drivers"},
    "sim_target": {"core", "drivers"},
    "runtime": {"core", "drivers"},
    "assembly": {"runtime", "sim_target", "core", "drivers"},
    "commands": {"assembly", "runtime", "sim_target", "core", "drivers"},
}


def layer(module: str) -> str:
    parts = module.split(".")
    if parts[0] in ("drivers", "sim_target"):
        return parts[0]
    if len(parts) == 1:  # ehs_bench/__init__: the version only
        return "core"
    if parts[1] == "core":
        return "core"
    if parts[1] in COMMANDS:
        return "commands"
    if parts[1] in ASSEMBLY:
        return "assembly"
    return "runtime"


def test_every_import_goes_down_or_sideways() -> None:
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    wrong = []
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            a, b = layer(importer), layer(imported)
            if a != b and b not in MAY_IMPORT[a]:
                for d in graph.get_import_details(importer=importer, imported=imported):
                    wrong.append(
                        f"{importer} ({a}) imports {imported} ({b}) at line "
                        f"{d['line_number']}: {d['line_contents']}"
                    )
    assert not wrong, "\n".join(wrong)


def test_the_layer_table_knows_every_command_and_assembly_module() -> None:
    names = {p.stem for p in (ROOT / "ehs_bench").iterdir()}
    assert set(COMMANDS) | set(ASSEMBLY) <= names


def _function_level_imports(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] in PACKAGES:
                    out.append(f"{path.relative_to(root)}:{node.lineno}: {name}")
    return out


def test_no_import_of_ours_inside_a_function() -> None:
    found = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found += _function_level_imports(path)
    assert not found, "\n".join(found)


def test_the_checks_can_fail(tmp_path: Path) -> None:
    """The layer table and the scan flag what they must (a check that cannot fail proves
    nothing)."""
    assert layer("drivers.protocol") == "drivers" and layer("ehs_bench.loop") == "runtime"
    assert layer("ehs_bench.core.model") == "core" and layer("ehs_bench.bench") == "assembly"
    assert "runtime" not in MAY_IMPORT["sim_target"] and not MAY_IMPORT["drivers"]
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import math\n\ndef f():\n    from ehs_bench.config import load_rig\n"
        "    import numpy\n    return load_rig\n"
    )
    assert _function_level_imports(bad, tmp_path) == ["bad.py:4: ehs_bench.config"]
