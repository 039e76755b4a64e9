"""The codebase's shape (issue 23): imports point one way with no cycle, functions fit on a screen, and no
product file refers outside the repository."""

import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = {"recon": 0, "capture": 1, "calib": 2, "pipeline": 3, "bench": 4}  # each imports only lower ones
MAX_FUNCTION_LINES = 80


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        rel = p.relative_to(ROOT)
        if rel.parts[0] in LAYERS:
            out[".".join(rel.with_suffix("").parts).removesuffix(".__init__")] = p
    return out


def imports(name: str, path: pathlib.Path, known) -> set[str]:
    """The modules of `known` that `name` imports anywhere in its file (module level or inside functions)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.ImportFrom):
            base = pkg.split(".")[: len(pkg.split(".")) - n.level + 1] if n.level else []
            target = ".".join(base + ([n.module] if n.module else []))
            out |= {f"{target}.{a.name}" if f"{target}.{a.name}" in known else target for a in n.names}
        elif isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
    return {m for m in out if m in known and m != name}


def test_imports_point_down_and_form_no_cycle():
    mods = modules()
    graph = {name: imports(name, p, mods) for name, p in mods.items()}
    up = sorted((a, b) for a, bs in graph.items() for b in bs if LAYERS[b.split(".")[0]] > LAYERS[a.split(".")[0]])
    assert not up, f"imports that point up the layers {list(LAYERS)}: {up}"
    # a cycle: some module reaches itself (depth-first search with colours)
    state: dict[str, int] = {}

    def visit(v, path):
        state[v] = 1
        for w in graph[v]:
            if state.get(w) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(path[path.index(w) :] + [w])}")
            if w not in state:
                visit(w, path + [w])
        state[v] = 2

    for v in graph:
        if v not in state:
            visit(v, [v])


def test_functions_fit_on_a_screen():
    long = []
    for name, p in modules().items():
        for n in ast.walk(ast.parse(p.read_text())):
            if (
                isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
                and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES
            ):
                long.append(f"{name}.{n.name} ({n.end_lineno - n.lineno + 1} lines)")
    assert not long, f"functions longer than {MAX_FUNCTION_LINES} lines: {long}"


def test_recon_raises_the_projects_error_classes():
    """recon's expected failures raise recon.errors classes (InputError, OptionError: ValueErrors), not ValueError."""
    bare = []
    for name, p in modules().items():
        if name.split(".")[0] == "recon":
            for n in ast.walk(ast.parse(p.read_text())):
                exc = n.exc if isinstance(n, ast.Raise) else None
                exc = exc.func if isinstance(exc, ast.Call) else exc
                if isinstance(exc, ast.Name) and exc.id == "ValueError":
                    bare.append(f"{name}:{n.lineno}")
    assert not bare, f"raise ValueError in recon (use recon.errors.InputError or OptionError): {bare}"


PRODUCT = ("capture", "calib", "recon", "pipeline", "rigs", "README.md", "Makefile", "pyproject.toml")


def test_no_product_file_refers_outside_the_repository():
    """Tests and benchmarks may read ../shared/data (docs/ says where they look); the product may not."""
    files = [p for name in PRODUCT for p in ([ROOT / name] if (ROOT / name).is_file() else (ROOT / name).rglob("*"))]
    files += list((ROOT / "scripts").glob("*"))
    pattern = re.compile(rb"\.\./shared|/work/shared")
    bad = [
        str(p.relative_to(ROOT)) for p in files if p.is_file() and p.suffix != ".pyc" and pattern.search(p.read_bytes())
    ]
    assert not bad, f"product files that refer to ../shared: {bad}"


def test_every_package_face_lists_what_it_exports():
    """Each package's __init__ says what it is and lists its exports in __all__, every name resolving; capture's
    and pipeline's resolve on first use, so importing them loads neither numpy nor a camera library
    (pipeline.cli pins BLAS threads before numpy loads)."""
    import importlib
    import subprocess
    import sys

    for name in LAYERS:
        pkg = importlib.import_module(name)
        assert pkg.__doc__ and pkg.__all__, name
        for attr in pkg.__all__:
            assert getattr(pkg, attr) is not None, f"{name}.{attr}"
    code = "import sys, capture, pipeline; print(sorted({'numpy', 'gi', 'h5py'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
