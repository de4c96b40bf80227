"""The layering of docs/ARCHITECTURE.md §2, enforced on the source (ast, nothing imported).

* every import of one hvnet package by another goes down the layer list — function-level
  imports included, so a lazy import cannot hide a cycle;
* no cycle between modules at all (also inside a package);
* no ``_private`` name (or ``_private`` module) is imported across packages; a test may
  use the private names of the package it tests (``tests/<package>/…``) only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "hvnet"

#: Lowest first.  A package may import packages of lower layers only (not its siblings).
LAYERS: list[tuple[str, ...]] = [
    ("common",),
    ("geometry", "keypoints"),
    ("pose",),
    ("data", "runtime"),
    ("voting", "losses"),
    ("models",),
    ("checkpoint",),
    ("eval",),
    ("engine", "export", "baselines"),
    ("benchmarks",),
    ("apps",),
    ("cli",),
    ("__main__",),
]
LAYER_OF = {p: i for i, layer in enumerate(LAYERS) for p in layer}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _all_modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


MODULES = _all_modules()


def _resolve(target: str, names: list[str]) -> list[str]:
    """Module names an ``from target import names`` loads (a submodule when the name is one)."""
    out = []
    for n in names:
        sub = f"{target}.{n}"
        out.append(sub if sub in MODULES else target)
    return out or [target]


def _imports(path: Path, modname: str):
    """(line, imported module, imported names) of every hvnet import in a file, nested ones included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "hvnet" or a.name.startswith("hvnet."):
                    yield node.lineno, a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = modname.split(".") if is_pkg else modname.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "hvnet" or target.startswith("hvnet."):
                yield node.lineno, target, [a.name for a in node.names]


def _package(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def _private(mod: str, names: list[str]) -> list[str]:
    bad = [p for p in mod.split(".") if p.startswith("_") and not p.startswith("__")]
    bad += [n for n in names if n.startswith("_") and not n.startswith("__")]
    return bad


def _edges():
    for mod, path in MODULES.items():
        for line, target, names in _imports(path, mod):
            for dep in _resolve(target, names):
                yield mod, path, line, dep, names


def test_every_package_has_a_layer():
    pkgs = {_package(m) for m in MODULES} - {""}
    missing = sorted(pkgs - set(LAYER_OF))
    assert not missing, f"packages without a layer in LAYERS (and docs/ARCHITECTURE.md §2): {missing}"


def test_imports_go_down_the_layers():
    wrong = []
    for mod, path, line, dep, _ in _edges():
        a, b = _package(mod), _package(dep)
        if not a or not b or a == b:
            continue
        if LAYER_OF[b] >= LAYER_OF[a]:
            kind = "sibling" if LAYER_OF[b] == LAYER_OF[a] else "higher layer"
            wrong.append(f"{path.relative_to(ROOT)}:{line}: {mod} imports {dep} ({kind})")
    assert not wrong, "imports against docs/ARCHITECTURE.md §2:\n" + "\n".join(wrong)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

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
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_modules():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, _, _, dep, _ in _edges():
        if dep in MODULES and dep != mod:
            graph[mod].add(dep)
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_private_name_across_packages():
    wrong = []
    for mod, path, line, dep, names in _edges():
        if _package(mod) != _package(dep):
            bad = _private(dep, names)
            if bad:
                wrong.append(f"{path.relative_to(ROOT)}:{line}: {mod} imports {bad} from {dep}")
    assert not wrong, "private names imported across packages:\n" + "\n".join(sorted(set(wrong)))


@pytest.mark.parametrize("folder", ["tests", "scripts"])
def test_tests_and_scripts_use_public_names(folder):
    wrong = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        rel = path.relative_to(ROOT / folder).parts
        # tests/<package>/test_x.py and tests/test_<module>.py own that package's private names
        own = None
        if folder == "tests":
            own = rel[0] if len(rel) > 1 else Path(rel[0]).stem.removeprefix("test_")
        for line, target, names in _imports(path, f"{folder}.x"):
            for dep in _resolve(target, names):
                if own is not None and _package(dep) == own:
                    continue
                bad = _private(dep, names)
                if bad:
                    wrong.append(f"{folder}/{'/'.join(rel)}:{line}: imports {bad} from {dep}")
    assert not wrong, "private names used outside their package:\n" + "\n".join(sorted(set(wrong)))


#: What only the one inference pipeline (hvnet.runtime.estimator, docs/ARCHITECTURE.md §2.3) may do: crop a
#: box, localise a frame, map crop keypoints back, settle the roll.  hvnet/eval scores what the pipeline gives.
PIPELINE_ONLY = {
    "crop_frame",
    "zoom_affine",
    "warp_image",
    "warpAffine",
    "localize_frame",
    "localizer_input",
    "crop_to_frame",
    "settle_roll",
    "derotation_deg",
    "projected_box",
}


def _called_or_imported(path: Path) -> set[str]:
    """Every name ``path`` imports or calls (attribute calls by their last name)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Call):
            f = node.func
            names.add(f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", ""))
    return names


def test_eval_crops_and_localises_nothing_itself():
    """hvnet eval runs every method through the runtime's pipeline (torch models behind a backend), so the
    crop, the localiser, the way back and the roll loop are written once: none of them in hvnet/eval."""
    found = {
        str(p.relative_to(ROOT)): sorted(_called_or_imported(p) & PIPELINE_ONLY)
        for p in sorted((PKG / "eval").glob("*.py"))
    }
    assert not {k: v for k, v in found.items() if v}, found
    # the check sees what it looks for: the pipeline itself does all of it
    assert {"crop_to_frame", "settle_roll", "localize_frame"} <= _called_or_imported(PKG / "runtime" / "estimator.py")
