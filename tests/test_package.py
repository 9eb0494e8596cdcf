"""The package's public face and its command line."""

import drod
from drod.cli import main


def test_public_names_resolve():
    for name in drod.__all__:
        assert getattr(drod, name) is not None


def test_unknown_attribute_is_an_attribute_error():
    try:
        drod.no_such_thing  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("expected AttributeError")


def test_cli_without_command_prints_help(capsys):
    assert main([]) == 2
    assert "continue" in capsys.readouterr().out


def test_python_m_drod_is_the_console_script():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "drod", "relax", "--n", "0", "--alpha", "1", "--segments", "50"], capture_output=True,
                       text=True)
    # bad input through `python -m drod`: the CLI's one line and exit 2, as through `drod`
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("drod: error:") and "n" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_cli_unknown_option_is_one_line(capsys):
    try:
        main(["relax", "--bogus"])
    except SystemExit as exc:
        assert exc.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: error:") and "\n" not in err


# ----------------------------------------------------------------------------- layering (issue 20)
def _modules():
    """{dotted name: (imported modules, names imported from each)} of every module of drod, by AST."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "drod"
    out = {}
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        pkg = name if rel.name == "__init__" else name.rpartition(".")[0]
        deps = []
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                deps += [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    mod = ".".join(base + ([mod] if mod else []))
                deps += [(mod, a.name) for a in node.names]
        out[name] = deps
    return out


def test_only_the_kernel_and_launch_modules_import_warp():
    users = {m for m, deps in _modules().items() if any(d == "warp" or d.startswith("warp.") for d, _ in deps)}
    # the planar DER's and the 3D rod's kernel and launch modules
    assert users == {"drod.der.kernels", "drod.der.launch", "drod.rod3d.kernels", "drod.rod3d.launch"}


def test_no_module_uses_another_modules_private_names():
    bad = [(m, d, n) for m, deps in _modules().items() for d, n in deps
           if d.startswith("drod") and d != m and n is not None and n.startswith("_") and not n.startswith("__")]
    assert bad == []


def test_the_import_graph_has_no_cycle_and_runs_down_the_layers():
    mods = _modules()
    graph = {m: {d if d in mods else (f"{d}.{n}" if f"{d}.{n}" in mods else d) for d, n in deps if d.startswith("drod")}
             for m, deps in mods.items()}
    graph = {m: {d for d in ds if d in mods and d != m} for m, ds in graph.items()}

    # a cycle among the non-__init__ modules (an __init__ importing its own submodules is not one)
    inits = {m for m in mods if any(k.startswith(m + ".") for k in mods)}
    state = {}

    def visit(m, stack):
        state[m] = 1
        for d in graph[m]:
            if d in inits and m.startswith(d + "."):
                continue  # a module importing its own package's public face
            if state.get(d) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(stack + [m, d])}")
            if not state.get(d):
                visit(d, stack + [m])
        state[m] = 2

    for m in mods:
        if not state.get(m):
            visit(m, [])
    layer = {"drod.quantities": 0, "drod.status": 0, "drod.blas": 0, "drod.der": 1, "drod.reference": 1, "drod.plots": 1,
             "drod.ramp": 2, "drod.fit": 2, "drod.cli": 3}

    def level(m):
        for k in sorted(layer, key=len, reverse=True):
            if m == k or m.startswith(k + "."):
                return layer[k]
        return None

    up = [(m, d) for m, ds in graph.items() for d in ds
          if level(m) is not None and level(d) is not None and level(d) > level(m)]
    assert up == []
    assert not any(d.startswith("drod.der") for d in set().union(*(graph[m] for m in mods if m.startswith("drod.reference"))))
    assert not any(d.startswith("drod.reference") for d in set().union(*(graph[m] for m in mods if m.startswith("drod.der"))))
