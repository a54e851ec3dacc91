#!/usr/bin/env python3
"""Reports import circles between the modules of each crate of the workspace.

Usage: python3 scripts/import_cycles.py [WORKSPACE_DIR]   (default: the script's parent's parent)

Crates: the workspace members and the root package of `WORKSPACE_DIR/Cargo.toml`, and every
directory right below it with a `Cargo.toml` and a `src/` (crates that are workspaces of their
own, such as the firmware). Each crate root in `src/` (`lib.rs`, `main.rs`, `bin/*.rs`) is one
module graph, walked along its `mod name;` declarations (`a.rs` or `a/mod.rs`).

Module A imports module B when A's code names B's items: `use crate::...`, `use super::...`,
`use self::...` (use trees expanded), and `crate::...::x`, `super::...::x`, `self::...::x` paths
elsewhere. `super` and `self` are resolved against the (inline) module the path stands in; the
edge goes from A's file module to the longest prefix of the named path that is a file module.
Edges between a module and its ancestor or descendant are dropped (a parent re-exporting its
children is fine). Comments, string and character literals are blanked before the scan.

Prints every strongly connected component of more than one module, with one example line per
edge inside it, and exits 1; otherwise prints "no import cycles in N modules" and exits 0. A `.rs`
file under a `src/` that no crate root reaches (or a `mod` without its file) is a warning on
stderr. Not handled: `#[path]` attributes, modules declared inside macros, and edges between
inline modules of one file (an inline module's paths count for its file's module).
"""

import glob
import os
import re
import signal
import sys

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None


# ---------------------------------------------------------------------------------------------
# Source text: blank comments and literals, keep line breaks and offsets.

_RAW_STRING = re.compile(r'[bc]?r(#*)"')
_CHAR = re.compile(r"'(?:\\(?:x[0-9a-fA-F]{2}|u\{[0-9a-fA-F_]{1,6}\}|.)|[^\\'\n])'")
_IDENT_CHAR = re.compile(r"[A-Za-z0-9_]")


def _blank(text):
    return re.sub(r"[^\n]", " ", text)


def strip_source(src):
    """`src` with comments, strings and char literals replaced by spaces (same length)."""
    out = []
    i, n = 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
            out.append(_blank(src[i:j]))
            i = j
        elif src.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif src.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(_blank(src[i:j]))
            i = j
        elif c in "rbc" and (i == 0 or not _IDENT_CHAR.match(src[i - 1])) and _RAW_STRING.match(src, i):
            m = _RAW_STRING.match(src, i)
            end = src.find('"' + m.group(1), m.end())
            j = n if end < 0 else end + 1 + len(m.group(1))
            out.append(_blank(src[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            j = min(j + 1, n)
            out.append(_blank(src[i:j]))
            i = j
        elif c == "'":
            m = _CHAR.match(src, i)
            if m:
                out.append(_blank(m.group(0)))
                i = m.end()
            else:  # a lifetime or a label
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


_TOKEN = re.compile(r"\$?[A-Za-z_][A-Za-z0-9_]*|r#[A-Za-z_][A-Za-z0-9_]*|::|[^\sA-Za-z0-9_]")


def tokenize(text):
    """(token, offset) pairs of stripped source (numbers are dropped, they name nothing)."""
    return [(m.group(0), m.start()) for m in _TOKEN.finditer(text)]


def _is_ident(tok):
    return bool(re.fullmatch(r"\$?[A-Za-z_][A-Za-z0-9_]*|r#[A-Za-z_][A-Za-z0-9_]*", tok))


# ---------------------------------------------------------------------------------------------
# One file: its `mod` declarations and the paths it names.


def _parse_use_tree(toks, j):
    """Paths (segment lists) of the use tree starting at `toks[j]`, and the index after it."""
    prefix = []
    if j < len(toks) and toks[j][0] == "::":
        j += 1
    while j < len(toks):
        tok = toks[j][0]
        if tok == "{":
            j += 1
            paths = []
            while j < len(toks) and toks[j][0] != "}":
                sub, j = _parse_use_tree(toks, j)
                paths.extend(prefix + s for s in sub)
                if j < len(toks) and toks[j][0] == ",":
                    j += 1
                elif j < len(toks) and toks[j][0] != "}":
                    j += 1  # unexpected token: skip it
            return paths, j + 1
        if tok == "*":
            return [prefix], j + 1
        if _is_ident(tok):
            prefix.append(tok)
            j += 1
            if j < len(toks) and toks[j][0] == "::":
                j += 1
                continue
            if j + 1 < len(toks) and toks[j][0] == "as":
                j += 2
            return [prefix], j
        return [prefix], j
    return [prefix], j


def scan_file(src):
    """(mod declarations, named paths) of one file.

    A declaration is (inline module path, name); a named path is (inline module path, segments,
    offset), for paths starting with `crate`, `$crate`, `super` or `self`.
    """
    toks = tokenize(strip_source(src))
    decls, paths = [], []
    stack = []  # one entry per open brace: the inline module's name, or None
    inline = lambda: [name for name in stack if name is not None]  # noqa: E731
    j = 0
    while j < len(toks):
        tok, off = toks[j]
        if tok == "mod" and j + 2 < len(toks) and _is_ident(toks[j + 1][0]):
            name, after = toks[j + 1][0], toks[j + 2][0]
            if after == ";":
                decls.append((inline(), name))
                j += 3
                continue
            if after == "{":
                stack.append(name)
                j += 3
                continue
        if tok == "{":
            stack.append(None)
        elif tok == "}":
            if stack:
                stack.pop()
        elif tok == "use":
            trees, k = _parse_use_tree(toks, j + 1)
            for p in trees:
                if p and p[0] in ("crate", "$crate", "super", "self"):
                    paths.append((inline(), p, off))
            j = k
            continue
        elif tok in ("crate", "$crate", "super", "self") and j + 1 < len(toks) and toks[j + 1][0] == "::":
            if j == 0 or toks[j - 1][0] != "::":
                segs, k = [tok], j + 1
                while k + 1 < len(toks) and toks[k][0] == "::" and _is_ident(toks[k + 1][0]):
                    segs.append(toks[k + 1][0])
                    k += 2
                paths.append((inline(), segs, off))
                j = k
                continue
        j += 1
    return decls, paths


# ---------------------------------------------------------------------------------------------
# Crates and their module trees.


def workspace_crates(root):
    """Package directories (relative to `root`, "." for the root package), sorted."""
    manifest = os.path.join(root, "Cargo.toml")
    with open(manifest, "rb") as f:
        raw = f.read()
    members, has_package = [], False
    if tomllib is not None:
        data = tomllib.loads(raw.decode())
        members = list(data.get("workspace", {}).get("members", []))
        has_package = "package" in data
    else:
        text = raw.decode()
        m = re.search(r"^\[workspace\][^\[]*?^members\s*=\s*\[(.*?)\]", text, re.S | re.M)
        if m:
            members = re.findall(r'"([^"]+)"', m.group(1))
        has_package = re.search(r"^\[package\]", text, re.M) is not None
    dirs = set()
    if has_package:
        dirs.add(".")
    for pattern in members:
        if "*" in pattern:
            for d in glob.glob(os.path.join(root, pattern)):
                if os.path.isfile(os.path.join(d, "Cargo.toml")):
                    dirs.add(os.path.relpath(d, root))
        else:
            dirs.add(os.path.normpath(pattern))
    for entry in os.listdir(root):
        d = os.path.join(root, entry)
        if entry in ("target", ".git") or not os.path.isdir(d):
            continue
        if os.path.isfile(os.path.join(d, "Cargo.toml")) and os.path.isdir(os.path.join(d, "src")):
            dirs.add(entry)
    return sorted(dirs)


def crate_roots(root, crate):
    src = os.path.normpath(os.path.join(root, crate, "src"))
    roots = [os.path.join(src, name) for name in ("lib.rs", "main.rs")]
    bin_dir = os.path.join(src, "bin")
    if os.path.isdir(bin_dir):
        for entry in sorted(os.listdir(bin_dir)):
            p = os.path.join(bin_dir, entry)
            roots.append(p if entry.endswith(".rs") else os.path.join(p, "main.rs"))
    return [r for r in roots if os.path.isfile(r)]


class Module:
    def __init__(self, path, file, src):
        self.path = path  # tuple of names below `crate`
        self.file = file
        self.src = src
        self.decls, self.paths = scan_file(src)
        self.lines = src.splitlines()

    def line_of(self, offset):
        return self.src.count("\n", 0, offset) + 1


def module_tree(root_file, warn):
    """{module path: Module} of the crate rooted at `root_file`, along `mod` declarations."""
    modules = {}
    todo = [((), root_file)]
    while todo:
        path, file = todo.pop()
        with open(file, encoding="utf-8") as f:
            m = Module(path, file, f.read())
        modules[path] = m
        base = os.path.basename(file)
        if not path or base == "mod.rs":
            child_dir = os.path.dirname(file)
        else:
            child_dir = os.path.join(os.path.dirname(file), base[:-3])
        for inline, name in m.decls:
            d = os.path.join(child_dir, *inline)
            for cand in (os.path.join(d, name + ".rs"), os.path.join(d, name, "mod.rs")):
                if os.path.isfile(cand):
                    todo.append((path + tuple(inline) + (name,), cand))
                    break
            else:
                warn(f"{os.path.relpath(file)}: no file for `mod {name};`")
    return modules


def resolve(module, inline, segs, known):
    """The file module that path `segs` (in inline module `inline` of `module`) names, or None."""
    head, rest = segs[0], segs[1:]
    if head in ("crate", "$crate"):
        base = ()
    else:
        base = module.path + tuple(inline)
        if head == "super":
            base = base[:-1] if base else None
            while base is not None and rest and rest[0] == "super":
                base = base[:-1] if base else None
                rest = rest[1:]
            if base is None:
                return None
    full = base + tuple(s for s in rest if s != "self")
    for k in range(len(full), -1, -1):
        if full[:k] in known:
            return full[:k]
    return None


def related(a, b):
    """`a` and `b` are the same module or one is an ancestor of the other."""
    k = min(len(a), len(b))
    return a[:k] == b[:k]


def edges_of(modules):
    """{(from, to): (file, line number, line text)}: the first line naming `to` in `from`."""
    edges = {}
    for m in modules.values():
        for inline, segs, off in m.paths:
            target = resolve(m, inline, segs, modules)
            if target is None or related(m.path, target):
                continue
            key = (m.path, target)
            if key not in edges:
                n = m.line_of(off)
                edges[key] = (m.file, n, m.lines[n - 1].strip())
    return edges


def strongly_connected(nodes, edges):
    """Tarjan's algorithm, iterative: the components, each a sorted list."""
    succ = {n: [] for n in nodes}
    for a, b in edges:
        succ[a].append(b)
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = 0
    for start in sorted(nodes):
        if start in index:
            continue
        work = [(start, iter(sorted(succ[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(succ[w]))))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                comps.append(sorted(comp))
    return comps


def show(path):
    return "::".join(("crate",) + path)


def main(argv):
    if hasattr(signal, "SIGPIPE"):  # quiet when piped into `head`
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    root = argv[1] if len(argv) > 1 else os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    root = os.path.normpath(root)
    os.chdir(root)
    warnings = []
    total, cycles = 0, 0
    for crate in workspace_crates("."):
        seen = set()
        for root_file in crate_roots(".", crate):
            modules = module_tree(root_file, warnings.append)
            seen.update(os.path.normpath(m.file) for m in modules.values())
            total += len(modules)
            edges = edges_of(modules)
            for comp in strongly_connected(modules, edges):
                if len(comp) < 2:
                    continue
                cycles += 1
                members = set(comp)
                print(f"import cycle in {os.path.relpath(root_file)} ({len(comp)} modules):")
                for p in comp:
                    print(f"  {show(p)}  ({os.path.relpath(modules[p].file)})")
                for (a, b), (file, n, text) in sorted(edges.items()):
                    if a in members and b in members:
                        print(f"    {show(a)} -> {show(b)}  {os.path.relpath(file)}:{n}: {text}")
        src = os.path.normpath(os.path.join(crate, "src"))
        for d, _, files in os.walk(src):
            for f in sorted(files):
                p = os.path.normpath(os.path.join(d, f))
                if f.endswith(".rs") and p not in seen:
                    warnings.append(f"{p}: in no module tree of {crate} (not scanned)")
    sys.stdout.flush()
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    sys.stderr.flush()
    if cycles:
        print(f"{cycles} import cycle(s) in {total} modules")
        return 1
    print(f"no import cycles in {total} modules")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
