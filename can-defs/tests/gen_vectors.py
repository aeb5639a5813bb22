#!/usr/bin/env python3
"""Regenerates can-defs/tests/vectors.json from can-defs/felbrake.dbc with cantools.

The Rust crate must encode the same physical values to the same bytes and
decode the bytes back to the same values; `tests/golden.rs` checks it. The
E2E profile 1 checksum is computed here independently of the Rust code: the
CRC-8 SAE J1850 polynomial from crccheck's catalogue entry, with the register
started at 0x00 and no final XOR, as E2E_P01 chains Crc_CalculateCRC8.

Usage: python3 can-defs/tests/gen_vectors.py [--check]
  --check   do not write; exit 1 if the checked-in file differs.
"""
import json
import pathlib
import random
import sys

import cantools
from crccheck.crc import Crc8SaeJ1850

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from vectors_out import write_or_check  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
DBC = HERE.parent / "felbrake.dbc"
OUT = HERE / "vectors.json"


class Crc8P01(Crc8SaeJ1850):
    """SAE J1850's polynomial with the register as E2E profile 1 leaves it."""

    _initvalue = 0x00
    _xor_output = 0x00


def e2e_crc(data_id: int, payload: bytes) -> int:
    return Crc8P01.calc(bytes([data_id & 0xFF, data_id >> 8]) + payload[1:])


def on_grid(sig, rng):
    """A random physical value of the signal that lies exactly on its raw grid."""
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    raw = rng.randint(lo, hi)
    return raw, raw * sig.scale + sig.offset


def protect(db, msg, values, counter):
    values = dict(values, CHECKSUM=0, COUNTER=counter)
    data = db.encode_message(msg.frame_id, values, strict=False)
    crc = e2e_crc(msg.dbc.attributes["E2E_DataID"].value, data)
    values["CHECKSUM"] = crc
    return db.encode_message(msg.frame_id, values, strict=False)


def main():
    db = cantools.database.load_file(str(DBC))
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B, "crccheck catalogue changed"
    rng = random.Random(20261212)
    vectors = []
    for msg in db.messages:
        payload = [s for s in msg.signals if s.name not in ("CHECKSUM", "COUNTER")]
        data_id = msg.dbc.attributes["E2E_DataID"].value
        cases = []
        # The bounds of every signal, then random values on the grid.
        cases.append({s.name: s.minimum for s in payload})
        cases.append({s.name: s.maximum for s in payload})
        for _ in range(8):
            cases.append({s.name: on_grid(s, rng)[1] for s in payload})
        for i, values in enumerate(cases):
            counter = (i * 3 + msg.frame_id) % 15
            data = protect(db, msg, values, counter)
            decoded = db.decode_message(msg.frame_id, data, decode_choices=False)
            vectors.append({
                "message": msg.name,
                "id": msg.frame_id,
                "data_id": data_id,
                "period_ms": msg.cycle_time,
                "expect": "ok",
                "counter": counter,
                "signals": {s.name: decoded[s.name] for s in payload},
                "data": data.hex(),
            })
        # A flipped payload bit must fail the checksum.
        data = bytearray(protect(db, msg, cases[2], 5))
        data[7] ^= 0x10
        vectors.append({"message": msg.name, "id": msg.frame_id, "expect": "bad_checksum",
                        "data": bytes(data).hex()})
        # A short frame must fail the length check.
        vectors.append({"message": msg.name, "id": msg.frame_id, "expect": "wrong_length",
                        "data": protect(db, msg, cases[2], 5)[:7].hex()})
        # A raw value past the DBC maximum (where the bit field allows one),
        # correctly protected, must fail the range check.
        for s in payload:
            top_raw = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            if top_raw * s.scale + s.offset > s.maximum + s.scale / 2:
                values = dict(cases[2])
                values[s.name] = top_raw * s.scale + s.offset
                vectors.append({"message": msg.name, "id": msg.frame_id,
                                "expect": "out_of_range", "signal": s.name,
                                "data": protect(db, msg, values, 7).hex()})
    text = json.dumps({"generator": "can-defs/tests/gen_vectors.py",
                       "cantools": cantools.__version__,
                       "vectors": vectors}, indent=1, sort_keys=True) + "\n"
    # The cantools version is informative; the vectors must agree.
    strip = lambda t: [l for l in t.splitlines() if '"cantools"' not in l]
    write_or_check(OUT, text, len(vectors), lambda old, new: strip(old) == strip(new))

if __name__ == "__main__":
    main()
