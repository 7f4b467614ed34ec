"""The package's shape: imports flow one way down the pipeline, and light modules stay light."""
import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fmapjax"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """fmapjax modules `path` imports anywhere (top level or inside a function)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        found |= {n for n in names if n in modules and n != "fmapjax"}
    return found


def import_graph() -> dict[str, set[str]]:
    files = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(f) for f in files}
    return {module_name(f): imports_of(f, modules) - {module_name(f)} for f in files}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_circle_among_fmapjax_modules():
    graph = import_graph()
    assert graph["fmapjax.cli"] >= {"fmapjax.matching"}  # the graph sees imports in functions
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_floors_of_the_pipeline():
    graph = import_graph()

    def below(module):  # everything `module` reaches
        seen, todo = set(), [module]
        while todo:
            for nxt in graph[todo.pop()] - seen:
                seen.add(nxt)
                todo.append(nxt)
        return seen

    assert below("fmapjax.config") == {"fmapjax.errors"}
    assert not below("fmapjax.frames") & {"fmapjax.align", "fmapjax.spectral", "fmapjax.data.prepare"}
    assert "fmapjax.train" not in below("fmapjax.pipeline")
    assert not below("fmapjax.align") & {"fmapjax.matching", "fmapjax.cli"}
    assert "fmapjax.cli" not in set().union(*(below(m) for m in graph if m != "fmapjax.cli"))


def loaded_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "; import sys; print(' '.join(sys.modules))"],
                         capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_light_modules_do_not_load_jax_and_closed_form_does_not_load_jaxopt():
    assert "jax" not in loaded_after("import fmapjax, fmapjax.config, fmapjax.frames")
    closed = loaded_after("import fmapjax, fmapjax.matching, fmapjax.fmap, fmapjax.losses, "
                          "fmapjax.train")
    assert "jax" in closed and "jaxopt" not in closed


def test_alignment_files_ship_as_package_data():
    # A non-editable install must train and evaluate with them: inside the package, and
    # named in the package data.
    import tomllib

    from fmapjax.data import prepare

    for dataset in ("FAUST_r", "SCAPE_a", "SMAL_r"):
        path = prepare.alignment_file(dataset)
        assert path.is_file() and PACKAGE in path.parents, path
    project = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())
    assert "alignments/*.json" in project["tool"]["setuptools"]["package-data"]["fmapjax.data"]
