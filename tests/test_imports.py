"""Static import hygiene: no import cycle in jaxpoke, no private name imported from outside.

Both checks read the sources with `ast` (nothing is imported), and both count
every import statement, at module level or inside a function: a function-level
import still runs, and still ties the two modules together.
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "jaxpoke"


def package_modules() -> dict[str, pathlib.Path]:
  """Dotted module name -> source file, for every module of the package."""
  modules = {}
  for path in sorted((ROOT / PACKAGE).rglob("*.py")):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
      parts.pop()
    modules[".".join(parts)] = path
  return modules


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool,
              modules: dict) -> set[str]:
  """The package modules one import statement in `module` loads by name.

  `from a import b` loads a.b when that is a module, else a (b is a name in
  it). The parent packages an import also runs are not counted: a package
  that imports its own submodules would otherwise be a cycle with each.
  """
  if isinstance(node, ast.Import):
    targets = [alias.name for alias in node.names]
  else:
    base = node.module or ""
    if node.level:
      anchor = module.split(".") if is_package else module.split(".")[:-1]
      anchor = anchor[:len(anchor) - (node.level - 1)]
      base = ".".join(anchor + ([base] if base else []))
    targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
               for alias in node.names]
  found = set()
  for name in targets:
    # `import a.b.c` where only a.b is a module of ours (c a name or non-Python).
    while name and name not in modules:
      name = name.rpartition(".")[0]
    if name and name != module:
      found.add(name)
  return found


def import_graph() -> dict[str, set[str]]:
  """Module -> the package modules it imports, module- and function-level."""
  modules = package_modules()
  graph = {}
  for name, path in modules.items():
    tree = ast.parse(path.read_text(), filename=str(path))
    edges = set()
    for node in ast.walk(tree):
      if isinstance(node, (ast.Import, ast.ImportFrom)):
        edges |= _imported(node, name, path.name == "__init__.py", modules)
    graph[name] = edges
  return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[tuple[str, ...]]:
  """Tarjan's strongly connected components of more than one module, sorted."""
  index, low, stack, on_stack, found = {}, {}, [], set(), []

  def visit(v):
    index[v] = low[v] = len(index)
    stack.append(v)
    on_stack.add(v)
    for w in sorted(graph.get(v, ())):
      if w not in index:
        visit(w)
        low[v] = min(low[v], low[w])
      elif w in on_stack:
        low[v] = min(low[v], index[w])
    if low[v] == index[v]:
      component = []
      while True:
        w = stack.pop()
        on_stack.discard(w)
        component.append(w)
        if w == v:
          break
      if len(component) > 1:
        found.append(tuple(sorted(component)))

  for v in sorted(graph):
    if v not in index:
      visit(v)
  return sorted(found)


def private_imports(folders=("tests", "experiments")) -> set[tuple[str, str, str]]:
  """(file, module, name) of every `from jaxpoke... import _name` under `folders`."""
  found = set()
  for folder in folders:
    for path in sorted((ROOT / folder).rglob("*.py")):
      tree = ast.parse(path.read_text(), filename=str(path))
      for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom) or node.level:
          continue
        module = node.module or ""
        if module != PACKAGE and not module.startswith(PACKAGE + "."):
          continue
        for alias in node.names:
          if alias.name.startswith("_") and not alias.name.startswith("__"):
            found.add((path.relative_to(ROOT).as_posix(), module, alias.name))
  return found


def test_checker_finds_a_cycle_and_resolves_relative_imports():
  graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
  assert strongly_connected(graph) == [("a", "b", "c")]
  modules = {"p": None, "p.q": None, "p.q.r": None, "p.s": None}
  relative = ast.parse("from .r import x\nfrom .. import s\nfrom ..s import y").body
  assert set().union(*(_imported(n, "p.q", True, modules) for n in relative)) == {"p.q.r", "p.s"}
  absolute = ast.parse("import p.q.r.z\nfrom p import q").body
  assert set().union(*(_imported(n, "p.s", False, modules) for n in absolute)) == {"p.q.r", "p.q"}


def test_no_import_cycle_in_the_package():
  cycles = set(strongly_connected(import_graph()))
  unexpected = sorted(cycles)
  assert not unexpected, "import cycles (each a set of modules importing each other):\n" + (
      "\n".join(" <-> ".join(c) for c in unexpected))


def test_no_private_name_imported_by_tests_or_experiments():
  unexpected = sorted(private_imports())
  assert not unexpected, ("private names imported (make them public or test through the "
                          "public API):\n" + "\n".join(f"{f}: from {m} import {n}"
                                                      for f, m, n in unexpected))

