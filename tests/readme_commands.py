#!/usr/bin/env python3
"""Runs the README's shell commands as written, the way a reader would.

Every ```sh block is run, line by line, from the repository's root with
target/release on PATH (so `felbrake` is the binary just built), except:

- blocks whose info string says `no-test`: they need a CAN bus, root, a
  log of the reader's own, or minutes of fuzzing;
- the line `./tests/run`: this is part of it.

The examples write to fixed paths under /tmp; those are removed first, so
that a log the README names `-001` is this run's (felbrake never writes
over a log: on a second run it would be `-002`).

Exits non-zero, naming the line, at the first command that fails.
"""

import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def blocks(text):
    for m in re.finditer(r"^```(\w+)([^\n]*)\n(.*?)^```", text, re.S | re.M):
        lang, info, body = m.group(1), m.group(2), m.group(3)
        if lang in ("sh", "bash"):
            yield info.split(), body


def main():
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
        text = f.read()
    env = dict(os.environ)
    env["PATH"] = os.path.join(ROOT, "target", "release") + os.pathsep + env["PATH"]
    ran = skipped = 0
    tested = "\n".join(body for info, body in blocks(text) if "no-test" not in info)
    for path in sorted(set(re.findall(r"/tmp/[\w.-]+", tested))):
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        elif os.path.lexists(path):
            os.remove(path)
    for info, body in blocks(text):
        if "no-test" in info:
            skipped += 1
            continue
        for line in body.splitlines():
            cmd = line.split("#", 1)[0].strip()
            if not cmd or cmd == "./tests/run":
                continue
            print(f"$ {cmd}", flush=True)
            r = subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=ROOT, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if r.returncode != 0:
                sys.stderr.write(r.stderr)
                sys.exit(f"README command failed (exit {r.returncode}): {cmd}")
            ran += 1
    if ran == 0:
        sys.exit("no README command found to run")
    print(f"README: {ran} commands ran as written; {skipped} blocks marked no-test")


if __name__ == "__main__":
    main()
