#!/usr/bin/env python3
"""The layering rules, checked on the sources and on the build's link lines.

- pipeline/ never includes sim/ or validation/; sim/ includes only the foundation of pipeline/
  (pipeline/io, pipeline/geometry) and never validation/;
- no include loops between folders (a folder is the directory holding a file, e.g.
  validation/cli and validation/ci);
- the pipeline's targets (twin_io, twin_geometry, twin_pipeline) link no twin_sim or
  twin_validation, and twin_sim links no twin_pipeline or twin_validation, as CMake resolved
  them (LINK_LIBRARIES written at generate time into the file given as the second argument).

Usage: check_layering.py SOURCE_DIR LINKS_FILE. Prints each violation on one line and exits 1
when there is any.
"""
import pathlib
import re
import sys

INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)
FOUNDATION = ("pipeline/io", "pipeline/geometry")
LAYERS = ("pipeline", "sim", "validation")


def folder_graph(root):
    edges = {}  # folder -> {folder: first "file: include" that makes the edge}
    for layer in LAYERS:
        for f in sorted((root / layer).rglob("*")):
            if f.suffix not in (".cpp", ".hpp", ".in") or not f.is_file():
                continue
            src = f.relative_to(root).parent.as_posix()
            for inc in INCLUDE.findall(f.read_text(errors="replace")):
                if not inc.startswith(tuple(l + "/" for l in LAYERS)):
                    continue
                dst = pathlib.PurePosixPath(inc).parent.as_posix()
                if dst != src:
                    edges.setdefault(src, {}).setdefault(
                        dst, f"{f.relative_to(root).as_posix()}: {inc}")
    return edges


def rule_violations(edges):
    out = []
    for src, dsts in sorted(edges.items()):
        for dst, where in sorted(dsts.items()):
            if src.startswith("pipeline") and dst.split("/")[0] in ("sim", "validation"):
                out.append(f"the pipeline includes the {dst.split('/')[0]} layer: {where}")
            if src.startswith("sim") and dst.startswith("validation"):
                out.append(f"sim includes validation: {where}")
            if src.startswith("sim") and dst.startswith("pipeline") and not dst.startswith(
                    FOUNDATION):
                out.append(f"sim includes the pipeline beyond its foundation: {where}")
    return out


def cycles(edges):
    """Strongly connected components of more than one folder (Tarjan)."""
    index, low, on, stack, comps, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(set(edges) | {d for ds in edges.values() for d in ds}):
        if v not in index:
            visit(v)
    out = []
    for comp in comps:
        parts = [f"{a} -> {b} ({edges[a][b]})" for a in comp for b in comp
                 if b in edges.get(a, {})]
        out.append("an include loop between folders: " + "; ".join(parts))
    return out


def link_violations(links_file):
    out = []
    forbidden = {
        "twin_io": ("twin_sim", "twin::sim", "twin_validation", "twin::validation",
                    "twin_pipeline", "twin::pipeline"),
        "twin_geometry": ("twin_sim", "twin::sim", "twin_validation", "twin::validation",
                          "twin_pipeline", "twin::pipeline"),
        "twin_pipeline": ("twin_sim", "twin::sim", "twin_validation", "twin::validation"),
        "twin_bag": ("twin_sim", "twin::sim", "twin_validation", "twin::validation"),
        "twin_sim": ("twin_pipeline", "twin::pipeline", "twin_validation", "twin::validation"),
    }
    seen = set()
    for line in pathlib.Path(links_file).read_text().splitlines():
        target, _, libs = line.partition(":")
        target = target.strip()
        seen.add(target)
        for lib in libs.replace(";", " ").split():
            if lib in forbidden.get(target, ()):
                out.append(f"{target} links {lib}")
    for target in forbidden:
        if target not in seen:
            out.append(f"{links_file} has no link line for {target}")
    return out


def main():
    if len(sys.argv) != 3:
        print("usage: check_layering.py SOURCE_DIR LINKS_FILE", file=sys.stderr)
        return 2
    root = pathlib.Path(sys.argv[1])
    edges = folder_graph(root)
    problems = rule_violations(edges) + cycles(edges) + link_violations(sys.argv[2])
    for p in problems:
        print(p)
    n = sum(len(d) for d in edges.values())
    print(f"layering: {len(edges)} folders, {n} folder-to-folder include edges, "
          f"{len(problems)} violations")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
