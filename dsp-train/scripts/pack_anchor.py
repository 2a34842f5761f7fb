#!/usr/bin/env python3
"""Packs a dsp-anchor-mlp/1 file: each layer's "weight" rows become "weight_f32", the float32
values row after row, little-endian, base64-encoded. Lossless for weights that are float32
values (every shipped anchor's are; the script checks), and a quarter of the size.

    python3 dsp-train/scripts/pack_anchor.py IN.json OUT.json

Every other field (provenance included) is kept as it is; "packed_from" records the input's
SHA-256.
"""
import base64
import hashlib
import json
import struct
import sys


def pack(path_in, path_out):
    raw = open(path_in, "rb").read()
    doc = json.loads(raw)
    if doc.get("format") != "dsp-anchor-mlp/1":
        sys.exit(f"{path_in}: not a dsp-anchor-mlp/1 file")
    for k, layer in enumerate(doc["layers"]):
        rows = layer.pop("weight")
        flat = [v for row in rows for v in row]
        packed = struct.pack(f"<{len(flat)}f", *flat)
        back = struct.unpack(f"<{len(flat)}f", packed)
        if any(a != b for a, b in zip(flat, back)):
            sys.exit(f"{path_in}: layers[{k}] has weights that are not float32 values")
        layer["weight_f32"] = base64.b64encode(packed).decode("ascii")
    doc["packed_from"] = {"sha256": hashlib.sha256(raw).hexdigest(), "tool": "dsp-train/scripts/pack_anchor.py"}
    with open(path_out, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
        f.write("\n")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    pack(sys.argv[1], sys.argv[2])
