"""The house's rule: layers point one way. geometry/errors/cache -> config/rng -> world, models,
planning -> belief -> agent -> sim -> bench/report/perf/viz/envs -> cli; nothing imports a layer
above its own (function-level imports included), so the truth (sim) never reaches the agent."""

import ast
from pathlib import Path

import m3p

LAYERS = [{"geometry", "errors", "cache", "jit", "libm", "provenance"}, {"config", "config_file", "rng"},
          {"world", "models", "planning"}, {"belief"}, {"agent", "amcl_agent"}, {"sim"},
          {"bench", "report", "perf", "scaling", "soak", "viz", "envs", "ros2"}, {"cli"}]
LAYER_OF = {name: k for k, names in enumerate(LAYERS) for name in names}
ROOT = Path(m3p.__file__).parent


def _top(module_path: Path) -> str:
    rel = module_path.relative_to(ROOT).with_suffix("")
    return rel.parts[0]


def _imported_tops(path: Path):
    tree = ast.parse(path.read_text())
    pkg = path.relative_to(ROOT).parent.parts
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if node.module and node.module.startswith("m3p."):
                    yield node.module.split(".")[1], node.lineno
                continue
            base = pkg[:len(pkg) - (node.level - 1)] if node.level > 1 else pkg
            parts = list(base) + (node.module.split(".") if node.module else [])
            if parts:
                yield parts[0], node.lineno
            else:  # "from . import x" at the package root
                for alias in node.names:
                    yield alias.name, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("m3p."):
                    yield alias.name.split(".")[1], node.lineno


def test_no_module_imports_a_layer_above_its_own():
    wrong = []
    for path in sorted(ROOT.rglob("*.py")):
        if path.parent == ROOT and path.name == "__init__.py":
            continue  # the package's front door re-exports the public names
        me = _top(path)
        for other, line in _imported_tops(path):
            if other != me and other in LAYER_OF and LAYER_OF[other] > LAYER_OF[me]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {other}")
    assert not wrong, "\n".join(wrong)
    assert set(LAYER_OF) >= {_top(p) for p in ROOT.rglob("*.py") if _top(p) != "__init__"}
