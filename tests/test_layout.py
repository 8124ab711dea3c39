"""The package's layout, read from the source with ``ast`` (nothing is imported but formation4d itself):

* no import circle between modules (every ``import`` counts, also those inside functions);
* the core (everything but cli, files, export, plotting, simulate and ``__main__``) never imports cli, files,
  export, plotting or simulate; export, plotting and files never import cli;
* ``missions/`` is core and pure: it reads and writes no files (no pathlib, os, io, json, csv, shutil, tempfile);
  reading exported missions back is the edge's (``simulate``), writing them the exporter's;
* the package docstring's map names every module;
* the static figures never import plotly and the interactive view never imports matplotlib;
* every command lives in ``formation4d/cli/`` and is listed in ``formation4d.cli.COMMANDS``.

A package ``__init__`` importing its own submodules is fine: importing ``pkg.sub`` runs ``pkg/__init__`` first,
but that implicit step is not an edge here; only the imports written in the source are.
"""

from __future__ import annotations

import ast
import functools
from dataclasses import dataclass
from pathlib import Path

import formation4d

PACKAGE = "formation4d"
ROOT = Path(formation4d.__file__).resolve().parent
EDGE = ("cli", "files", "export", "plotting", "simulate", "dynamics", "replan", "__main__")
"""Top-level parts of the package that are not the core."""
PURE = ("missions",)
"""Core rooms that touch no file: arrays, dicts and item lists in and out."""
FILE_MODULES = ("pathlib", "os", "io", "json", "csv", "shutil", "tempfile")


@dataclass(frozen=True)
class Import:
    source: str
    target: str
    line: int
    text: str

    def __str__(self):
        return f"{self.source} -> {self.target} ({_path(self.source)}:{self.line}: {self.text})"


def _path(module: str) -> str:
    return _MODULES[module][0].relative_to(ROOT.parent).as_posix()


def _modules(root: Path) -> dict:
    """{dotted name: (path, is_package)} for every .py file under ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_pkg)
    return out


_MODULES = _modules(ROOT)


def _known(name: str, modules) -> str | None:
    """The longest prefix of ``name`` that is one of our modules (``pkg.mod.attr`` -> ``pkg.mod``)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


@functools.cache
def _parsed(path: Path):
    """``(source lines, ast)`` of one file, read and parsed once for every test of this module."""
    text = path.read_text(encoding="utf-8")
    return text.splitlines(), ast.parse(text, filename=str(path))


def _first_line(lines, node) -> str:
    """The first line of ``node``'s source (what ``ast.get_source_segment(...).splitlines()[0]`` gives, without
    splitting the file again for every node; offsets are UTF-8 bytes)."""
    line = lines[node.lineno - 1].encode("utf-8")
    return line[node.col_offset : node.end_col_offset if node.end_lineno == node.lineno else None].decode("utf-8")


def imports(modules=None) -> list[Import]:
    """Every intra-package import written in the source (module level and inside functions)."""
    if modules is None:
        return list(_package_imports())
    edges = []
    for name, (path, is_pkg) in modules.items():
        lines, tree = _parsed(path)
        package = name if is_pkg else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                # ``from pkg import sub`` imports the submodule; ``from mod import name`` imports mod
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in dict.fromkeys(targets):
                target = _known(t, modules)
                if target is not None and target != name:
                    edges.append(Import(name, target, node.lineno, _first_line(lines, node)))
    return edges


@functools.cache
def _package_imports() -> tuple:
    return tuple(imports(_MODULES))


def find_cycles(edges: list[Import]) -> list[list[Import]]:
    """One circle (as its list of imports) per strongly connected set of modules that has one."""
    graph: dict[str, list[Import]] = {}
    for e in edges:
        graph.setdefault(e.source, []).append(e)
        graph.setdefault(e.target, [])
    index, low, stack, on_stack, sccs = {}, {}, [], set(), []

    def strongconnect(v):  # Tarjan; the package is small, recursion depth is fine
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for e in graph[v]:
            w = e.target
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.add(w)
                if w == v:
                    break
            if len(scc) > 1:
                sccs.append(scc)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    cycles = []
    for scc in sccs:  # a shortest path back to the start, through the set, names the imports to untangle
        start = min(scc)
        prev = {start: None}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for e in graph[v]:
                    if e.target not in scc:
                        continue
                    if e.target == start:
                        found = e
                        break
                    if e.target not in prev:
                        prev[e.target] = e
                        nxt.append(e.target)
                if found is not None:
                    break
            frontier = nxt
        path = [found]
        while prev[path[0].source] is not None:
            path.insert(0, prev[path[0].source])
        cycles.append(path)
    return cycles


def _part(module: str) -> str:
    """``formation4d.cli.plan`` -> ``cli``; the package's own ``__init__`` -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_import_circle():
    cycles = find_cycles(imports())
    assert not cycles, "import circle(s):\n" + "\n".join("  " + "\n    ".join(str(e) for e in c) for c in cycles)


def test_core_never_imports_the_edge():
    bad = [e for e in imports() if _part(e.source) not in EDGE and _part(e.target) in EDGE]
    assert not bad, "core modules must not import " + ", ".join(EDGE) + ":\n" + "\n".join(f"  {e}" for e in bad)


def test_export_plotting_and_files_never_import_the_cli():
    bad = [
        e
        for e in imports()
        if _part(e.source) in ("export", "plotting", "files") and _part(e.target) in ("cli", "__main__")
    ]
    assert not bad, "export, plotting and files must not import the CLI:\n" + "\n".join(f"  {e}" for e in bad)


def _third_party(module: str) -> list[tuple[str, int]]:
    tree = _parsed(_MODULES[module][0])[1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name.split(".")[0], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.append((node.module.split(".")[0], node.lineno))
    return out


def test_pure_rooms_touch_no_file():
    bad = [
        f"  {_path(m)}:{line}: imports {lib}"
        for m in _MODULES
        if _part(m) in PURE
        for lib, line in _third_party(m)
        if lib in FILE_MODULES
    ]
    assert not bad, ", ".join(PURE) + " must not read or write files:\n" + "\n".join(bad)


def test_the_map_names_every_module():
    """Every module and package of formation4d appears as ````name```` in the package docstring's map."""
    doc = formation4d.__doc__
    missing = sorted(
        m
        for m in _MODULES
        if m != PACKAGE
        and not m.endswith("__main__")
        and f"``{m.rpartition('.')[2]}``" not in doc
        and f"``{m.rpartition('.')[2]}/``" not in doc
    )
    assert not missing, "the package docstring's map does not name: " + ", ".join(missing)


def test_figures_and_view_keep_to_their_own_library():
    rules = {f"{PACKAGE}.plotting.figures": ("plotly",), f"{PACKAGE}.plotting.view": ("matplotlib", "mpl_toolkits")}
    bad = [
        f"  {_path(m)}:{line}: imports {lib}"
        for m, libs in rules.items()
        for lib, line in _third_party(m)
        if lib in libs
    ]
    assert not bad, "figures must not import plotly, the view not matplotlib:\n" + "\n".join(bad)


def test_every_command_lives_in_cli():
    from formation4d.cli import COMMANDS

    defining = set()
    for name, (path, _) in _MODULES.items():
        tree = _parsed(path)[1]
        if any(
            isinstance(n, ast.FunctionDef) and (n.name == "add_parser" or n.name.startswith("cmd_")) for n in tree.body
        ):
            defining.add(name)
    outside = sorted(m for m in defining if _part(m) != "cli")
    assert not outside, f"commands outside formation4d/cli/: {', '.join(outside)}"
    listed = {c.__name__ for c in COMMANDS}
    assert listed == {m for m in defining if _part(m) == "cli"}, (
        f"formation4d.cli.COMMANDS lists {sorted(listed)}, the command modules are {sorted(defining)}"
    )


MAX_PARAMETERS = 8
"""No function takes more than this many named parameters (a ``**overrides`` catch-all that
:func:`formation4d.settings.resolve` puts onto the setting groups aside): settings travel as objects."""
OVER_THE_LIMIT: dict = {}
"""Functions allowed over the limit, by module (none: the numba kernels of the exact scans and of the dual sweep
take their arrays bundled in tuples, unpacked outside the parallel loop)."""


def test_no_function_takes_more_than_eight_parameters():
    """Outside the command line's argument plumbing (``cli/``)."""
    bad = []
    for name, (path, _) in _MODULES.items():
        if _part(name) == "cli":
            continue
        for node in ast.walk(_parsed(path)[1]):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None)
                fn = getattr(node, "name", "<lambda>")
                if count > MAX_PARAMETERS and fn not in OVER_THE_LIMIT.get(name, ()):
                    bad.append(f"  {_path(name)}:{node.lineno}: {fn} takes {count} parameters")
    assert not bad, f"functions with more than {MAX_PARAMETERS} parameters:\n" + "\n".join(bad)
