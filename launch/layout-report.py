#!/usr/bin/env python3
"""The layout checks of a tidy tree, by hand: files over 600 lines and functions over 100
(tests aside), public functions returning Result<_, String>, and circles between the
modules of one crate (from their `crate::` imports).

    python3 launch/layout-report.py
"""
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CRATES = ["protocol", "world", "arbiter", "learner", "agent", "launch", "gateway", "tests"]


def sources(test_files=False):
    for crate in CRATES:
        for root, _, files in os.walk(os.path.join(ROOT, crate)):
            for f in sorted(files):
                path = os.path.join(root, f)
                is_test = f == "tests.rs" or "/tests/" in path or crate == "tests"
                if f.endswith(".rs") and (test_files or not is_test):
                    yield crate, path


def long_functions(lines, limit):
    for i, line in enumerate(lines):
        m = re.match(r"^(\s*)(pub(\([^)]*\))?\s+)?(async\s+)?(const\s+)?fn\s+(\w+)", line)
        if not m or line.rstrip().endswith(";"):
            continue
        indent = m.group(1)
        j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith(indent + "}")
                  and len(lines[k]) - len(lines[k].lstrip()) == len(indent)), len(lines))
        if j - i + 1 > limit:
            yield m.group(6), j - i + 1


def module_edges(crate):
    edges = set()
    for c, path in sources():
        if c != crate or "/bin/" in path or path.endswith("main.rs"):
            continue
        rel = os.path.relpath(path, os.path.join(ROOT, crate, "src"))
        module = re.sub(r"\.rs$", "", rel.split("/")[0])
        text = "\n".join(l for l in open(path).read().split("\n") if not l.strip().startswith("//"))
        targets = re.findall(r"crate::([a-z_]+)", text)
        for group in re.findall(r"crate::\{([^}]*)\}", text):
            targets += [p.strip().split("::")[0] for p in group.split(",") if p.strip()[:1].islower()]
        edges |= {(module, t) for t in targets if t != module}
    return edges


def cycles(edges):
    graph, found, color = {}, [], {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)

    def visit(u, stack):
        color[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if color.get(v) == 1:
                found.append(" -> ".join(stack[stack.index(v):] + [v]))
            elif not color.get(v):
                visit(v, stack)
        stack.pop()
        color[u] = 2

    for u in sorted(graph):
        if not color.get(u):
            visit(u, [])
    return found


def main():
    problems = 0
    for crate, path in sources():
        lines = open(path).read().split("\n")
        rel = os.path.relpath(path, ROOT)
        if len(lines) > 600:
            print(f"file over 600 lines: {rel} ({len(lines)})")
            problems += 1
        for name, n in long_functions(lines, 100):
            print(f"function over 100 lines: {rel}: {name} ({n})")
            problems += 1
        text = "\n".join(lines)
        for m in re.finditer(r"pub fn (\w+)[^{;]*?Result<[^{;]*, String>\s*\{", text):
            print(f"Result<_, String> at a boundary: {rel}: {m.group(1)}")
            problems += 1
    for crate in CRATES[:-1]:
        for c in cycles(module_edges(crate)):
            print(f"module circle in {crate}: {c}")
            problems += 1
    print(f"{problems} finding(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
