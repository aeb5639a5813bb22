"""What both vector generators do with their result: write it, or with
--check compare it with the checked-in file and exit 1 if it differs."""
import sys


def write_or_check(out, text, count, same=lambda old, new: old == new):
    """Writes `text` to `out`, or checks it against `out` under `--check`;
    `same` compares the old and the new text."""
    if "--check" in sys.argv:
        old = out.read_text() if out.exists() else ""
        if not same(old, text):
            print(f"{out} is out of date: run {sys.argv[0]}", file=sys.stderr)
            sys.exit(1)
        print(f"{out.name}: {count} vectors up to date")
        return
    out.write_text(text)
    print(f"wrote {count} vectors to {out}")
