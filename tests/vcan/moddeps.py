#!/usr/bin/env python3
"""Prints the kernel modules to insmod, dependencies first, for the named
modules, from DIR/modules.dep (made by depmod).

Usage: moddeps.py /path/to/lib/modules/VERSION MODULE...
"""
import os
import sys


def main():
    moddir, wanted = sys.argv[1], sys.argv[2:]
    deps = {}
    by_name = {}
    with open(os.path.join(moddir, "modules.dep")) as f:
        for line in f:
            path, _, rest = line.partition(":")
            deps[path] = rest.split()
            name = os.path.basename(path).split(".ko")[0].replace("-", "_")
            by_name[name] = path
    order = []

    def visit(path):
        if path in order:
            return
        # modules.dep lists a module's dependencies, nearest last; each of
        # them has its own line, so resolving them recursively is enough.
        for d in deps[path]:
            visit(d)
        order.append(path)

    for w in wanted:
        key = w.replace("-", "_")
        if key not in by_name:
            sys.exit(f"moddeps.py: no module {w} in {moddir}")
        visit(by_name[key])
    print("\n".join(order))


if __name__ == "__main__":
    main()
