#!/usr/bin/env python3
"""Lists import circles between the source files of each crate of the workspace.

A file `a.rs` imports `b.rs` when it names `crate::b` or `super::b` (or `self::b` from the
file that declares `b`) in library code, not in comments or the unit tests at a file's end. Each strongly connected group of more than one file is a
circle; the script prints them and exits 1, or prints `no import circles` and exits 0.

usage: scripts/check/import_cycles.py [CRATES_DIR]   (default crates/)
"""
import re
import sys
from pathlib import Path


def module_of(src: Path, f: Path) -> tuple:
    parts = list(f.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def edges(src: Path, files: dict) -> dict:
    out = {m: set() for m in files}
    for mod, f in files.items():
        code = re.sub(r"//[^\n]*", "", f.read_text(errors="replace"))
        # Unit tests (the `#[cfg(test)]` module each file ends with) are not the library's imports.
        code = code.split("#[cfg(test)]")[0]
        for m in re.finditer(r"\b(crate|super|self)((?:::\w+)+)", code):
            root, path = m.group(1), m.group(2).split("::")[1:]
            if root == "crate":
                base = ()
            elif root == "super":
                base = mod[:-1]
            else:
                base = mod
            target = base
            best = None
            for p in path:
                target = target + (p,)
                if target in files:
                    best = target
            if best and best != mod and not (len(best) < len(mod) and mod[: len(best)] == best):
                out[mod].add(best)
    return out


def circles(graph: dict) -> list:
    index, low, stack, on, found, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def main() -> int:
    crates = Path(sys.argv[1] if len(sys.argv) > 1 else "crates")
    bad = 0
    for src in sorted(crates.glob("*/src")):
        files = {module_of(src, f): f for f in src.rglob("*.rs")}
        for group in circles(edges(src, files)):
            bad += 1
            names = ", ".join(str(files[m].relative_to(crates.parent)) for m in group)
            print(f"import circle in {src.parent.name}: {names}")
    if bad == 0:
        print("no import circles")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
