"""The import layers of docs/architecture.md: no import circle, the store without torch, and no
module over 500 lines."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("symoden_bench", "baselines")


def _modules() -> dict[str, Path]:
    """Every module of the packages, by dotted name (a package by its own name)."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _top_level(body):
    """The statements run when the module is imported: the module's own, and those inside its
    top-level ``if``/``try``/``with`` blocks, but not ``if TYPE_CHECKING:`` (never run)."""
    for node in body:
        if isinstance(node, ast.If):
            if "TYPE_CHECKING" in ast.unparse(node.test):
                yield from _top_level(node.orelse)
                continue
            yield from _top_level(node.body)
            yield from _top_level(node.orelse)
        elif isinstance(node, ast.Try):
            for block in (node.body, *(h.body for h in node.handlers), node.orelse,
                          node.finalbody):
                yield from _top_level(block)
        elif isinstance(node, ast.With):
            yield from _top_level(node.body)
        else:
            yield node


def _everywhere(tree):
    """Every statement of the module, in its functions too, but not under ``if TYPE_CHECKING:``
    (annotations only)."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                yield child
                yield from _everywhere(child)
            continue
        yield node
        yield from _everywhere(node)


def _imported(node, name: str, is_package: bool, modules) -> set[str]:
    """The modules of the packages that the import statement ``node`` of module ``name``
    imports (``from P import M`` imports ``P.M`` where that is a module, else ``P``)."""
    if isinstance(node, ast.Import):
        targets = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        source = node.module
        if node.level:                          # relative: from the module's own package
            base = name.split(".") if is_package else name.split(".")[:-1]
            base = base[:len(base) - node.level + 1]
            source = ".".join(base + ([node.module] if node.module else []))
        targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source
                   for a in node.names]
    else:
        return set()
    return {t for t in targets if t in modules and t != name}


def import_graph(at_import_time: bool = True) -> dict[str, set[str]]:
    """Which modules of the packages each module imports: when it is imported (its top-level
    statements), or also when its functions run (``at_import_time=False``)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        nodes = _top_level(tree.body) if at_import_time else _everywhere(tree)
        graph[name] = set().union(*(_imported(n, name, path.name == "__init__.py", modules)
                                    for n in nodes))
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its modules, the first repeated last), or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == "open":
                return stack[stack.index(n):] + [n]
            if n not in state and (cycle := visit(n)):
                return cycle
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_packages_have_no_import_circle():
    """The modules import one way (docs/architecture.md, "Import layers"), and a function that
    imports upwards when called (its column there) closes no circle either: no module needs, even
    at call time, a module that needs it."""
    at_import, every = import_graph(), import_graph(at_import_time=False)
    assert "symoden_bench.store" in every and "baselines.hnn" in every
    assert all(at_import[m] <= every[m] for m in every)
    cycle = find_cycle(every)
    assert cycle is None, "import circle: " + " -> ".join([cycle[0], *(
        b if b in at_import[a] else f"{b} (in a function of {a})"
        for a, b in zip(cycle, cycle[1:]))])


def test_a_store_is_read_without_torch(tmp_path):
    """Importing the store, the run specification and the run folder, and reading a run's record
    (its id checked against its spec.json), load neither torch nor MuJoCo."""
    code = f"""
import sys
from pathlib import Path
from symoden_bench import runfolder, runspec, store
spec = runspec.RunSpec(runspec.TrainConfig(epochs=3))
run = store.open_store(Path({str(tmp_path)!r})) / "runs" / spec.id
run.mkdir()
store.write_json(run / "spec.json", spec.to_dict())
store.write_result(run, {{"id": spec.id, "status": "finished"}})
assert store.read_run(run).status == "finished" and runfolder.is_run_folder(run)
print(sorted(m for m in ("torch", "mujoco") if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_no_module_is_over_500_lines():
    """A module that outgrows 500 lines holds more than one concern (issue 23 split
    controllers/bench.py at 852, report.py at 655 and train.py at 566)."""
    long = {name: n for name, path in _modules().items()
            if (n := len(path.read_text().splitlines())) > 500}
    assert not long, long
