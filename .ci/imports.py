#!/usr/bin/env python3
"""Import circles between the modules of each crate, and upward arrows in shared's model.

Usage, from the repository root:

    python3 .ci/imports.py

What it counts
--------------
For each crate's ``src/`` (shared, client, coordinator, worker, tests) it builds the graph of
which module imports from which:

* A module is a file. ``src/lib.rs`` is the crate root (``src/main.rs`` is the root of
  a crate of its own, the binary), ``a/mod.rs`` and ``a.rs`` are the module ``a``,
  ``a/b.rs`` is ``a::b``. An inline ``mod x { … }`` belongs to the file it is written
  in (``super`` inside it still means the module around it, as in Rust).
* An arrow A → B means that the code of file A names an item *defined* in file B,
  through
  - a ``use`` tree starting with ``crate``, ``super`` or ``self``, braces expanded
    (``use super::{a::X, b::{Y, Z}}`` gives arrows to ``a`` and ``b``), or starting
    with a child module the file declares (``use contact::Wall`` in
    ``forces/mod.rs``: the same path as ``use self::contact::Wall``, so it counts the
    same);
  - a path written inline in the code: ``crate::a::b``, ``super::x``, ``self::x``, or
    one that starts with a declared child module or with a module brought in by
    ``use``.
* A name that the target module only imports or re-exports (``pub use child::Name``,
  or a plain ``use`` that a child reaches through ``super::Name``) is followed to the
  module that defines it: a re-export is never taken for a definition.
* Not counted: comments, string and character literals, ``mod x;`` declarations (a
  parent declaring its children is not an import), ``#[cfg(test)] mod … { … }`` blocks
  and the files declared ``#[cfg(test)] mod x;`` (test code may import anything), paths
  into other crates (``shared::…`` from the coordinator, ``std::…``), and a file's
  arrows to itself. Which item a path names is read from the text: a name defined by
  ``fn``, ``struct``, ``enum``, ``trait``, ``type``, ``const``, ``static``, ``union``,
  ``mod`` or ``macro_rules!`` at the top level of a file is that file's.

What it prints
--------------
* For every crate, each strongly connected component of more than one module — a
  *circle*: modules that import one another, directly or round a loop, so that none
  can be read, tested or moved without the others — with the arrows inside it and the
  names each arrow carries (and the line of their first use).
* For ``shared/src/model`` only, the *upward arrows*: a file importing an item defined
  in the file of one of its own ancestor modules (``model/forces/contact.rs`` using an
  item of ``model/forces/mod.rs`` or of ``model/mod.rs``). An upward arrow is not a
  circle by itself, but the model is kept without any (ARCHITECTURE.md, "Layers"): a
  ``mod.rs`` there only declares and re-exports.

The last line is ``N circles, M upward arrows``; the exit status is 1 when either is
above 0, else 0.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

CRATES = ["shared", "client", "coordinator", "worker", "tests"]
# Where upward arrows are listed: (crate, module path).
UPWARD_SCOPE = ("shared", ("model",))

ModPath = tuple[str, ...]

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
VIS = r"(?:pub(?:\s*\([^)]*\))?\s+)?"
ATTR = r"#\[(?:[^\[\]]|\[[^\[\]]*\])*\]"

USE = re.compile(rf"(?<![\w:])({VIS})use\s+([^;]*);")
MOD_DECL = re.compile(rf"(?<![\w:]){VIS}mod\s+({IDENT})\s*;")
INLINE_MOD = re.compile(rf"(?<![\w:]){VIS}mod\s+({IDENT})\s*\{{")
TEST_MOD = re.compile(rf"#\[cfg\(test\)\]\s*(?:{ATTR}\s*)*{VIS}mod\s+({IDENT})\s*([{{;])")
ITEM = re.compile(
    rf"(?<![\w:])(?:fn|struct|enum|trait|type|const|static|union|mod)\s+({IDENT})"
    rf"|macro_rules!\s*({IDENT})"
)
PATH = re.compile(rf"(?<![\w:$#.])({IDENT}(?:\s*::\s*{IDENT})+)")
PATH_ROOTS = ("crate", "self", "super")


# --------------------------------------------------------------------------------------
# Source text: comments and literals blanked, test modules removed.


def blank(text: str) -> str:
    """The source with comments and the contents of string and character literals
    replaced by spaces (newlines kept, so that offsets and line numbers stay)."""
    out = list(text)
    n = len(text)

    def wipe(a: int, b: int) -> None:
        for k in range(a, min(b, n)):
            if out[k] != "\n":
                out[k] = " "

    def ident_char(k: int) -> bool:
        return 0 <= k < n and (text[k].isalnum() or text[k] == "_")

    i = 0
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            wipe(i, j)
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            wipe(i, j)
            i = j
        elif c in "rbc" and not ident_char(i - 1) and (m := re.match(r'(?:b|c)?r(#*)"', text[i:])):
            close = '"' + m.group(1)
            start = i + m.end()
            j = text.find(close, start)
            j = n if j < 0 else j
            wipe(start, j)
            i = j + len(close)
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            wipe(i + 1, j)
            i = j + 1
        elif c == "'":
            # A character literal ('x', '\n', '\u{7f}'); otherwise a lifetime or a label.
            if i + 1 < n and text[i + 1] == "\\":
                j = i + 2
                while j < n and text[j] != "'":
                    j += 2 if text[j] == "\\" else 1
                wipe(i + 1, j)
                i = j + 1
            elif i + 2 < n and text[i + 2] == "'":
                wipe(i + 1, i + 2)
                i += 3
            else:
                i += 1
        else:
            i += 1
    return "".join(out)


def matching_brace(code: str, open_at: int) -> int:
    """The offset just past the brace that closes the one at `open_at`."""
    depth = 0
    for k in range(open_at, len(code)):
        if code[k] == "{":
            depth += 1
        elif code[k] == "}":
            depth -= 1
            if depth == 0:
                return k + 1
    return len(code)


def drop_test_modules(code: str) -> tuple[str, set[str]]:
    """The code without its `#[cfg(test)] mod … { … }` blocks (blanked), and the names
    of the test-only file modules it declares (`#[cfg(test)] mod x;`)."""
    test_files: set[str] = set()
    pos = 0
    while m := TEST_MOD.search(code, pos):
        if m.group(2) == ";":
            test_files.add(m.group(1))
            pos = m.end()
            continue
        end = matching_brace(code, m.end() - 1)
        gone = "".join("\n" if ch == "\n" else " " for ch in code[m.start() : end])
        code = code[: m.start()] + gone + code[end:]
        pos = m.start()
    return code, test_files


def depths(code: str) -> list[int]:
    """The brace depth at every offset of the code."""
    out, d = [], 0
    for ch in code:
        if ch == "}":
            d -= 1
        out.append(d)
        if ch == "{":
            d += 1
    return out


def line_of(code: str, offset: int) -> int:
    return code.count("\n", 0, offset) + 1


# --------------------------------------------------------------------------------------
# `use` trees.


def expand_use_tree(tree: str) -> list[tuple[list[str], str | None]]:
    """The paths of a `use` tree, braces expanded, each with the name it binds (None for
    a glob): `a::{self, b::C as D, *}` → (a, a), (a b C, D), (a, None)."""
    tokens = re.findall(rf"::|[{{}},*]|{IDENT}", tree)
    pos = 0

    def peek() -> str:
        return tokens[pos] if pos < len(tokens) else ""

    def parse(prefix: list[str]) -> list[tuple[list[str], str | None]]:
        nonlocal pos
        segs = list(prefix)
        while True:
            t = peek()
            if t == "::":
                pos += 1
            elif t == "{":
                pos += 1
                found: list[tuple[list[str], str | None]] = []
                while peek() not in ("}", ""):
                    if peek() == ",":
                        pos += 1
                    else:
                        found += parse(segs)
                pos += 1
                return found
            elif t == "*":
                pos += 1
                return [(segs, None)]
            elif re.fullmatch(IDENT, t):
                pos += 1
                if not (t == "self" and segs and segs == prefix):
                    segs.append(t)  # `a::{self}` names a itself
                if peek() == "as":
                    pos += 2
                    return [(segs, tokens[pos - 1])]
                if peek() != "::":
                    return [(segs, segs[-1])]
            else:
                return []

    out: list[tuple[list[str], str | None]] = []
    while pos < len(tokens):
        if peek() == ",":
            pos += 1
        else:
            before = pos
            out += parse([])
            pos = max(pos, before + 1)
    return out


# --------------------------------------------------------------------------------------
# A crate's modules and arrows.


@dataclass
class Use:
    scope: ModPath  # the module, inline or not, the `use` is written in
    segments: list[str]
    name: str | None  # the name it binds; None for a glob
    line: int
    top_level: bool  # at the top level of its module (not inside a function)


@dataclass
class Module:
    path: ModPath
    file: Path
    code: str = ""
    children: set[str] = field(default_factory=set)
    defined: set[str] = field(default_factory=set)
    uses: list[Use] = field(default_factory=list)
    # Inline modules: (start offset, end offset, module path).
    inline: list[tuple[int, int, ModPath]] = field(default_factory=list)

    def scope(self, offset: int) -> ModPath:
        """The module, inline or not, that the code at `offset` is in."""
        best = self.path
        for a, b, p in self.inline:
            if a <= offset < b and len(p) > len(best):
                best = p
        return best


class Crate:
    def __init__(self, name: str, src: Path, repo_root: Path, root_file: str = "lib.rs"):
        self.name = name
        self.repo_root = repo_root
        self.modules: dict[ModPath, Module] = {}
        self._load(src / root_file, ())
        # (from file, to file) → [(line, name)].
        self.edges: dict[tuple[ModPath, ModPath], list[tuple[int, str]]] = {}
        for m in list(self.modules.values()):
            self._arrows(m)

    def _load(self, file: Path, path: ModPath) -> None:
        code, test_children = drop_test_modules(blank(file.read_text()))
        m = Module(path=path, file=file, code=code)
        self.modules[path] = m
        depth = depths(code)
        m.children = {d.group(1) for d in MOD_DECL.finditer(code) if depth[d.start()] == 0}
        m.children -= test_children
        for im in INLINE_MOD.finditer(code):
            end = matching_brace(code, im.end() - 1)
            m.inline.append((im.start(), end, m.scope(im.start()) + (im.group(1),)))
        m.defined = {a or b for k in ITEM.finditer(code) if depth[k.start()] == 0 for a, b in [k.groups()]}
        for u in USE.finditer(code):
            scope = m.scope(u.start())
            # Top level of its scope: the depth of that inline module's body, or 0.
            body = next((depth[a] + 1 for a, _, p in m.inline if p == scope), 0)
            for segs, bound in expand_use_tree(u.group(2)):
                m.uses.append(Use(scope, segs, bound, line_of(code, u.start()), depth[u.start()] == body))
        base = file.parent if file.name in ("lib.rs", "main.rs", "mod.rs") else file.with_suffix("")
        for child in sorted(m.children):
            for candidate in (base / f"{child}.rs", base / child / "mod.rs"):
                if candidate.exists():
                    self._load(candidate, path + (child,))
                    break

    def _file_of(self, path: ModPath) -> ModPath:
        """The file module of a module path (an inline module's file)."""
        while path and path not in self.modules:
            path = path[:-1]
        return path

    def _module_aliases(self, m: Module, scope: ModPath) -> dict[str, ModPath]:
        """The names that `use`s of this scope bind to a module of the crate."""
        aliases = {}
        for u in m.uses:
            if u.scope == scope and u.name is not None:
                absolute = self._absolute(m, scope, u.segments, {})
                if absolute is not None and tuple(absolute) in self.modules:
                    aliases[u.name] = tuple(absolute)
        return aliases

    def _absolute(
        self, m: Module, scope: ModPath, segs: list[str], aliases: dict[str, ModPath]
    ) -> list[str] | None:
        """The crate-absolute segments of a path written in `scope` of `m`'s file, or
        None when the path leaves the crate (std, another crate, a local name)."""
        head, rest = segs[0], segs[1:]
        if head == "crate":
            return rest
        if head == "self":
            return list(scope) + rest
        if head == "super":
            base = list(scope)
            while True:
                if not base:
                    return None
                base.pop()
                if rest and rest[0] == "super":
                    rest = rest[1:]
                else:
                    return base + rest
        if scope == m.path and head in m.children:
            return list(scope) + segs
        if head in aliases:
            return list(aliases[head]) + rest
        return None

    def _defining(self, segs: list[str], seen: frozenset = frozenset()) -> tuple[ModPath, str]:
        """The module that defines what a crate-absolute path names, and the item's name
        ('' when the path names a module)."""
        k = len(segs)
        while k > 0 and tuple(segs[:k]) not in self.modules:
            k -= 1
        mod = tuple(segs[:k])
        if k == len(segs):
            return mod, ""
        name = segs[k]
        m = self.modules[mod]
        if name in m.defined or (mod, name) in seen:
            return mod, name
        seen = seen | {(mod, name)}
        top = [u for u in m.uses if u.scope == mod and u.top_level]
        aliases = self._module_aliases(m, mod)
        # Imported (or re-exported) by name: follow the import.
        for u in top:
            if u.name == name and (target := self._absolute(m, mod, u.segments, aliases)):
                return self._defining(target, seen)
        # Through a glob: where the name is defined behind it.
        for u in top:
            if u.name is None and (target := self._absolute(m, mod, u.segments, aliases)):
                d, n = self._defining(target + [name], seen)
                if n and n in self.modules[d].defined:
                    return d, n
        # Not found (an enum variant's path, a macro's item): taken as the module's own.
        return mod, name

    def _arrow(self, source: ModPath, segs: list[str] | None, line: int) -> None:
        if not segs:
            return
        target, name = self._defining(segs)
        target = self._file_of(target)
        if target != source:
            self.edges.setdefault((source, target), []).append((line, name or "(module)"))

    def _arrows(self, m: Module) -> None:
        aliases: dict[ModPath, dict[str, ModPath]] = {}

        def aliases_of(scope: ModPath) -> dict[str, ModPath]:
            if scope not in aliases:
                aliases[scope] = self._module_aliases(m, scope)
            return aliases[scope]

        for u in m.uses:
            absolute = self._absolute(m, u.scope, u.segments, aliases_of(u.scope))
            # A `use` of a module only names it: its items count where the code uses them.
            if absolute is None or (u.name is not None and tuple(absolute) in self.modules):
                continue
            self._arrow(m.path, absolute, u.line)
        code = USE.sub(lambda x: re.sub(r"[^\n]", " ", x.group(0)), m.code)
        for p in PATH.finditer(code):
            segs = re.split(r"\s*::\s*", p.group(1))
            scope = m.scope(p.start())
            known = aliases_of(scope)
            if segs[0] in PATH_ROOTS or segs[0] in known or (scope == m.path and segs[0] in m.children):
                self._arrow(m.path, self._absolute(m, scope, segs, known), line_of(code, p.start()))

    # -- what is printed ----------------------------------------------------------------

    def file_name(self, path: ModPath) -> str:
        return str(self.modules[path].file.relative_to(self.repo_root))

    def circles(self) -> list[list[ModPath]]:
        """The strongly connected components of more than one module (Tarjan)."""
        graph: dict[ModPath, list[ModPath]] = {p: [] for p in self.modules}
        for a, b in sorted(self.edges):
            graph[a].append(b)
        index: dict[ModPath, int] = {}
        low: dict[ModPath, int] = {}
        stack: list[ModPath] = []
        on_stack: set[ModPath] = set()
        found: list[list[ModPath]] = []

        def visit(v: ModPath) -> None:
            index[v] = low[v] = len(index)
            stack.append(v)
            on_stack.add(v)
            for w in graph[v]:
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
                    found.append(sorted(component))

        sys.setrecursionlimit(10_000)
        for v in sorted(graph):
            if v not in index:
                visit(v)
        return sorted(found)

    def upward(self, scope: ModPath) -> list[tuple[ModPath, ModPath]]:
        """The arrows from a module under `scope` to one of its own ancestors under it."""
        under = lambda p: p[: len(scope)] == scope  # noqa: E731
        return sorted(
            (a, b) for a, b in self.edges if under(a) and under(b) and len(b) < len(a) and a[: len(b)] == b
        )

    def describe(self, a: ModPath, b: ModPath) -> str:
        first: dict[str, int] = {}
        for line, name in sorted(self.edges[(a, b)]):
            first.setdefault(name, line)
        names = ", ".join(f"{n} (line {line})" for n, line in sorted(first.items(), key=lambda x: x[1]))
        return f"{self.file_name(a)} -> {self.file_name(b)}: {names}"


def main() -> int:
    repo = Path.cwd()
    total = 0
    upward = 0
    for name in CRATES:
        for root_file in ("lib.rs", "main.rs"):
            src = repo / name / "src"
            if not (src / root_file).exists():
                continue
            crate = Crate(name, src, repo, root_file)
            label = name if root_file == "lib.rs" else f"{name} (binary, src/main.rs)"
            circles = crate.circles()
            total += len(circles)
            print(f"{label}: {len(crate.modules)} modules, {len(crate.edges)} arrows, {len(circles)} circles")
            for k, component in enumerate(circles, 1):
                print(f"  circle {k}: {', '.join(crate.file_name(p) for p in component)}")
                members = set(component)
                for a, b in sorted(crate.edges):
                    if a in members and b in members:
                        print(f"    {crate.describe(a, b)}")
            if (name, root_file) == (UPWARD_SCOPE[0], "lib.rs"):
                up = crate.upward(UPWARD_SCOPE[1])
                where = "/".join((name, "src", *UPWARD_SCOPE[1]))
                upward += len(up)
                print(f"  upward arrows in {where}: {len(up)}")
                for a, b in up:
                    print(f"    {crate.describe(a, b)}")
    print(f"{total} circles, {upward} upward arrows")
    return 1 if total or upward else 0


if __name__ == "__main__":
    sys.exit(main())
