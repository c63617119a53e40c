"""The layering stays as issue 15 left it: no module-level mutable state, no frame or signature
introspection, no upward imports (a lower layer never imports a higher one); tests inject the stand-in
engine as a backend instead of patching a function."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "rkbcal"
MUTABLE_CALLS = {
    "dict",
    "list",
    "set",
    "defaultdict",
    "OrderedDict",
    "deque",
    "Counter",
    "Event",
    "Lock",
    "RLock",
    "WeakSet",
    "WeakValueDictionary",
    "Queue",
    "Condition",
    "Semaphore",
}
# lowest first: a module may import its own layer and the ones before it
LAYERS = [
    {"errors", "util", "limits"},
    {"stats"},
    # the experiment interface and registry sit with the case, which names its experiment; each experiment
    # (experiments.rcm) sits with the run layer it uses, loaded by the registry by name, as a plug-in is
    {"case", "rolling", "usermesh", "clump", "experiments"},
    {
        "run",
        "pile",
        "bulk_density",
        "synthetic",
        "discharge",
        "dynamic_angle",
        "experiments.rcm",
        "experiments.hopper",
        "experiments.drum",
    },
    {"plots", "render"},
    {"lab", "stages"},
    {"pipeline", "report", "testing"},
    {"cli"},
]


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        yield path, ast.parse(path.read_text())


def _mutable(node) -> bool:
    if isinstance(node, (ast.List, ast.Dict, ast.Set, ast.ListComp, ast.DictComp, ast.SetComp)):
        return True
    if isinstance(node, ast.Call):
        f = node.func
        return (f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")) in MUTABLE_CALLS
    return False


def test_no_module_level_mutable_state():
    found = []
    for path, tree in _modules():
        for node in tree.body:
            value = node.value if isinstance(node, (ast.Assign, ast.AnnAssign)) else None
            targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
            if value is not None and _mutable(value):
                found += [
                    f"{path.name}:{node.lineno} {t.id}"
                    for t in targets
                    if isinstance(t, ast.Name) and t.id != "__all__"
                ]
        found += [f"{path.name}:{n.lineno} global" for n in ast.walk(tree) if isinstance(n, ast.Global)]
    assert found == []


def test_no_frame_or_signature_introspection():
    found = []
    for path, tree in _modules():
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and n.attr in ("_getframe", "signature", "currentframe"):
                found.append(f"{path.name}:{n.lineno} {n.attr}")
    assert found == []


def _layer(module: str) -> int:
    parts = module.split(".")[1:] if module.startswith("rkbcal.") else module.split(".")
    for name in (".".join(parts[:2]), parts[0]):  # a subpackage's module may have a layer of its own
        for i, names in enumerate(LAYERS):
            if name in names:
                return i
    raise AssertionError(f"{module} is in no layer")


def test_no_upward_imports():
    bad = []
    for path, tree in _modules():
        rel = path.relative_to(PKG.parent).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        me = ".".join(parts)
        if me == "rkbcal":
            continue
        pkg = parts[:-1] if path.name != "__init__.py" else parts
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.level:
                base = pkg[: len(pkg) - (n.level - 1)]
                target = ".".join(base + ([n.module] if n.module else []))
                names = [f"{target}.{a.name}" for a in n.names] if target == "rkbcal" else [target]
                for t in names:
                    if t == "rkbcal.__version__":
                        continue
                    if _layer(t) > _layer(me):
                        bad.append(f"{me} imports {t}")
    assert bad == [], bad


def test_tests_inject_the_engine_instead_of_patching_it():
    # the stand-in engine is a Backend given to the runner; a test that replaced jobs.run_job (or
    # engine.find_liggghts) would skip analyse and the status logic and test less than it says
    found = []
    for path in sorted(Path(__file__).resolve().parent.glob("test_*.py")):
        if path.name == Path(__file__).name:
            continue  # this check names them
        tree = ast.parse(path.read_text())
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and n.attr in ("SyntheticEngine", "install", "installed"):
                found.append(f"{path.name}:{n.lineno} {n.attr}")
            if isinstance(n, ast.Constant) and n.value in ("run_job", "find_liggghts"):
                found.append(f"{path.name}:{n.lineno} patches {n.value}")
    assert found == []
