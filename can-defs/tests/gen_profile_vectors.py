#!/usr/bin/env python3
"""Regenerates can-defs/tests/profile_vectors.json with cantools from the DBC
files of every vehicle profile under profiles/.

For each message a profile names (its inputs, the radar's track messages, its
actuator messages), random payloads are decoded by cantools, every signal of
the message as its physical value; `tests/profile_vectors.rs` decodes the same
bytes with felbrake's run-time DBC reader and bit layouts and must agree, and
encodes the values back to the same bits. Where a profile names Toyota's
checksum, it is computed here from its definition in opendbc (the sum of the
identifier's two bytes, the length and every byte but the last, modulo 256),
independently of the Rust code.

Usage: python3 can-defs/tests/gen_profile_vectors.py [--check]
  --check   do not write; exit 1 if the checked-in file differs.
"""
import json
import pathlib
import random
import sys
import tomllib

import cantools

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from vectors_out import write_or_check  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
OUT = HERE / "profile_vectors.json"
PAYLOADS = 12


def toyota_checksum(frame_id: int, data: bytes) -> int:
    s = (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF) + len(data)
    return (s + sum(data[:-1])) & 0xFF


def named_messages(profile: dict):
    """(bus or None, message) of everything the profile reads or sends."""
    names = set()
    ws = profile.get("wheel_speeds")
    if ws:
        names.add((ws.get("bus"), ws["message"]))
    for key in ("brake_pressure",):
        if key in profile:
            names.add((profile[key].get("bus"), profile[key]["message"]))
    lead = profile.get("lead", {})
    if "object" in lead:
        names.add((lead["object"].get("bus"), lead["object"]["message"]))
    tracks = lead.get("tracks")
    if tracks:
        for n in range(tracks["count"]):
            for key in ("a_message", "b_message"):
                if key in tracks:
                    names.add((tracks.get("bus"), tracks[key].replace("{n}", str(n))))
    for ref in profile.get("driver", {}).values():
        names.add((ref.get("bus"), ref["message"]))
    out = profile.get("output", {})
    for key in ("brake_cmd", "status"):
        if key in out:
            names.add((out.get("bus"), out[key]["message"]))
    return names


def integrity_of(profile: dict, bus: str, name: str) -> str:
    """The message's own setting, else its bus's."""
    for m in profile.get("message", []):
        if m["name"] == name and m.get("bus", bus) == bus and "integrity" in m:
            return m["integrity"]
    b = next(b for b in profile["bus"] if b["name"] == bus)
    return b.get("integrity", "none")


def main():
    vectors = []
    for path in sorted((ROOT / "profiles").glob("*/profile.toml")):
        profile = tomllib.loads(path.read_text())
        dbs = {}
        for bus in profile["bus"]:
            db = cantools.database.Database(strict=False)
            for f in bus["dbc"]:
                db.add_dbc_file(str(path.parent / f))
            dbs[bus["name"]] = db
        default_bus = profile["bus"][0]["name"]
        rng = random.Random(20261223)
        for bus, name in sorted(named_messages(profile), key=lambda x: (x[0] or "", x[1])):
            bus = bus or default_bus
            msg = dbs[bus].get_message_by_name(name)
            toyota = integrity_of(profile, bus, name) == "toyota-checksum" and any(
                s.name == "CHECKSUM" for s in msg.signals
            )
            for _ in range(PAYLOADS):
                data = bytes(rng.randrange(256) for _ in range(msg.length))
                decoded = msg.decode(data, decode_choices=False, scaling=True, allow_truncated=False)
                signals = {
                    s.name: decoded[s.name]
                    for s in msg.signals
                    if not s.is_float and s.multiplexer_ids is None
                }
                v = {
                    "profile": path.parent.name,
                    "bus": bus,
                    "message": name,
                    "id": msg.frame_id,
                    "data": data.hex(),
                    "signals": signals,
                }
                if toyota:
                    v["toyota_checksum"] = toyota_checksum(msg.frame_id, data)
                vectors.append(v)
    text = json.dumps(vectors, indent=1, sort_keys=True) + "\n"
    write_or_check(OUT, text, len(vectors))

if __name__ == "__main__":
    main()
