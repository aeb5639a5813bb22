#!/usr/bin/env python3
"""Reads felbrake MCAP logs with the Python mcap reader, as a user without
felbrake's code would, and checks them: every channel has a JSON Schema,
every message validates against it, one /control/cycle per cycle with
consecutive indices, and the run's configuration as metadata.

Usage: tests/check_mcap.py FILE.mcap [FILE.mcap ...] [--cycles N]
Needs: pip install mcap==1.6.0 jsonschema==4.26.0 zstandard lz4
"""

import argparse
import json
import sys

import jsonschema
from mcap.reader import make_reader

TOPICS = {"/control/cycle", "/can/rx", "/can/tx", "/controller/weights", "/log"}


def check(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        missing = TOPICS - set(topics)
        assert not missing, f"{path}: channels missing: {missing}"
        validators = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema", (ch.topic, schema.encoding)
            assert ch.message_encoding == "json", (ch.topic, ch.message_encoding)
            validators[cid] = jsonschema.Draft202012Validator(json.loads(schema.data))
        counts = dict.fromkeys(TOPICS, 0)
        cycles = []
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            doc = json.loads(message.data)
            validators[channel.id].validate(doc)
            counts[channel.topic] += 1
            if channel.topic == "/control/cycle":
                cycles.append(doc["cycle"])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "felbrake.config" in meta, f"{path}: no felbrake.config metadata"
        assert "toml" in meta["felbrake.config"]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles))), f"{path}: cycle indices not consecutive"
    return counts, cycles


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--cycles", type=int, help="expected number of cycles over all files")
    a = ap.parse_args()
    total = 0
    for p in a.files:
        counts, cycles = check(p)
        total += len(cycles)
        print(f"{p}: ok, " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    if a.cycles is not None and total != a.cycles:
        sys.exit(f"expected {a.cycles} cycles, found {total}")


if __name__ == "__main__":
    main()
