"""The house rules of src/ (issue 28), read from the source itself with `ast`.

- no class over 400 lines, no module over 600;
- no function with more than 10 parameters, or 20 in the compiled kernels (src/topomem/engine/);
- no access to another module's underscore names: neither `from topomem.x import _y` nor
  `obj._y` on anything but `self` / `cls`, unless the module itself defines `_y` (a class of the
  module reading its own kind's state, or a module-level private of its own).

`KNOWN` lists what still breaks a rule, each with its measure today. A listed offender that no
longer breaks its rule fails too, so the list only shrinks. Each check is tried on a planted case.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "topomem"
MAX_CLASS, MAX_MODULE, MAX_PARAMS, MAX_KERNEL_PARAMS = 400, 600, 10, 20
# namedtuple's public API and CPython names that start with an underscore
PUBLIC_UNDERSCORE = {"_replace", "_make", "_asdict", "_fields", "_field_defaults", "_getframe", "_exit"}

# (rule, where): what still breaks a rule today. Remove an entry when its offender is fixed.
KNOWN: set[tuple[str, str]] = {
    ('private access', 'cli/__init__.py: ._usage_display_name'),
    ('private access', 'engine/refs.py: ._getvalue'),
}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if "__pycache__" not in p.parts)


def _name(path: Path) -> str:
    return path.relative_to(SRC).as_posix()


def _n_params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
    if a.args and a.args[0].arg in ("self", "cls"):
        n -= 1
    return n


def _jitted(tree: ast.Module) -> set[str]:
    """Names of the module's compiled kernels: functions under a numba decorator (`@njit`,
    `@njit(...)`, `@numba.jit`) or handed to one (`njit(...)(f)`)."""
    def is_jit(e) -> bool:
        e = e.func if isinstance(e, ast.Call) else e
        return "jit" in ast.unparse(e)
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and any(is_jit(d) for d in node.decorator_list):
            out.add(node.name)
        elif isinstance(node, ast.Call) and is_jit(node.func):
            out |= {a.id for a in node.args if isinstance(a, ast.Name)}
    return out


def offences(name: str, source: str) -> set[tuple[str, str]]:
    """Every rule the module `name` (a path under src/topomem) with text `source` breaks."""
    tree = ast.parse(source)
    out: set[tuple[str, str]] = set()
    if len(source.splitlines()) > MAX_MODULE:
        out.add(("module lines", name))
    jitted = _jitted(tree)
    own: set[str] = set()  # underscore names this module defines
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                own.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            own.add(node.target.id)
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            if node.end_lineno - node.lineno + 1 > MAX_CLASS:
                out.add(("class lines", f"{name}:{node.name}"))
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            kernel = name.startswith("engine/") or node.name in jitted
            if _n_params(node) > (MAX_KERNEL_PARAMS if kernel else MAX_PARAMS):
                out.add(("parameters", f"{name}:{node.name}"))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("topomem"):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    out.add(("private access", f"{name}: import {alias.name} from {node.module}"))
        elif isinstance(node, ast.Attribute):
            attr = node.attr
            if not attr.startswith("_") or attr.startswith("__") or attr in PUBLIC_UNDERSCORE:
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            if attr in own and not (isinstance(node.value, ast.Attribute)):
                continue  # the module's own kind (another instance of its class, its own private)
            out.add(("private access", f"{name}: .{attr}"))
    return out


def all_offences() -> set[tuple[str, str]]:
    found: set[tuple[str, str]] = set()
    for p in _modules():
        found |= offences(_name(p), p.read_text())
    return found


TESTS = Path(__file__).resolve().parent

# tests that still reach into the package's underscore names (tests use factories or public API)
KNOWN_TESTS: set[str] = set()


def private_names_in_tests() -> set[str]:
    """The private accesses of the test files (only that rule applies to tests)."""
    found = set()
    for p in sorted(TESTS.glob("test_*.py")):
        found |= {w for r, w in offences(p.name, p.read_text()) if r == "private access"}
    return found


def test_no_new_offence():
    new = sorted(all_offences() - KNOWN)
    assert not new, "breaks the house rules of src/ (tests/test_layout.py):\n" + "\n".join(f"{r}: {w}" for r, w in new)


def test_tests_reach_no_new_private_names():
    new = sorted(private_names_in_tests() - KNOWN_TESTS)
    assert not new, "tests reach into underscore names (use public API or a factory):\n" + "\n".join(new)
    fixed = sorted(KNOWN_TESTS - private_names_in_tests())
    assert not fixed, "no longer reaches into an underscore name; remove it from KNOWN_TESTS:\n" + "\n".join(fixed)


def test_known_list_shrinks():
    fixed = sorted(KNOWN - all_offences())
    assert not fixed, "no longer breaks its rule; remove it from KNOWN:\n" + "\n".join(f"{r}: {w}" for r, w in fixed)


# ---------------------------------------------------------------- each rule on a planted case
def test_finds_a_long_module_and_class():
    body = "class Big:\n" + "    x = 1\n" * 420 + "y = 2\n" * 200
    got = offences("model/big.py", body)
    assert ("module lines", "model/big.py") in got
    assert ("class lines", "model/big.py:Big") in got
    assert not offences("model/small.py", "class Small:\n    x = 1\n")


def test_finds_too_many_parameters_with_a_higher_bound_in_kernels():
    eleven = "def f(" + ", ".join(f"a{i}" for i in range(11)) + "):\n    pass\n"
    method = "class C:\n    def m(self, " + ", ".join(f"a{i}" for i in range(10)) + "):\n        pass\n"
    assert ("parameters", "io/x.py:f") in offences("io/x.py", eleven)
    assert not offences("io/x.py", method)  # self does not count
    assert not offences("engine/x.py", eleven)
    assert not offences("sim/x.py", "from numba import njit\n" + eleven + "g = njit(cache=True)(f)\n")
    assert ("parameters", "engine/x.py:f") in offences("engine/x.py", "def f(*a, " + ", ".join(f"b{i}" for i in range(20)) + "):\n    pass\n")


def test_finds_reaching_into_another_modules_privates():
    src = ("from topomem.engine.kernels import _dots\n"
           "def f(mem):\n    return mem._episodic\n")
    got = offences("io/store.py", src)
    assert ("private access", "io/store.py: import _dots from topomem.engine.kernels") in got
    assert ("private access", "io/store.py: ._episodic") in got
    own = ("class A:\n    def __init__(self):\n        self._x = 1\n"
           "    def same(self, other):\n        return other._x + self._x\n")
    assert not offences("model/a.py", own)  # its own kind's state
    chained = "class A:\n    def __init__(self):\n        self._x = 1\n    def f(self):\n        return self.b._x\n"
    assert ("private access", "model/a.py: ._x") in offences("model/a.py", chained)
    assert not offences("model/a.py", "def f(t):\n    return t._replace(a=1)\n")

