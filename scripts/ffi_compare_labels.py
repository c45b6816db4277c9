#!/usr/bin/env python3
"""Compares the labels trav_run (the C ABI) wrote with `trav infer`'s probabilities.

Usage: ffi_compare_labels.py INFER.npy LABELS.u8 U8_THRESHOLD

`trav infer` writes the u8 probability / 255 as f32 (NaN for a dropped point); the C label is
1 when round(255 p) >= the u8 threshold, 0 otherwise, 255 for a dropped point. Exit status 0
only when every point's label is identical.
"""
import ast, math, struct, sys
npy, raw, thr = sys.argv[1], sys.argv[2], int(sys.argv[3])
b = open(npy, "rb").read()
if b[:6] != b"\x93NUMPY":
    sys.exit(f"{npy}: not a .npy file")
if b[6] == 1:
    (hlen,), start = struct.unpack("<H", b[8:10]), 10
else:
    (hlen,), start = struct.unpack("<I", b[8:12]), 12
header = ast.literal_eval(b[start:start + hlen].decode("latin1"))
if header["descr"] != "<f4" or len(header["shape"]) != 1:
    sys.exit(f"{npy}: expected an N <f4 array, got {header}")
n = header["shape"][0]
probs = struct.unpack(f"<{n}f", b[start + hlen:start + hlen + 4 * n])
c = open(raw, "rb").read()
if len(c) != n:
    sys.exit(f"sizes differ: C {len(c)} labels, trav infer {n} probabilities")
# trav infer writes the u8 probability / 255 as f32 (NaN for a dropped point).
want = [255 if math.isnan(p) else int(round(p * 255.0) >= thr) for p in probs]
same = sum(1 for a, w in zip(c, want) if a == w)
kept = sum(1 for w in want if w != 255)
trav = sum(1 for w in want if w == 1)
print(f"labels: {same} of {n} identical ({100.0 * same / n:.4f}%); {kept} kept, "
      f"{trav} traversable, u8 threshold {thr}")
if same != n:
    bad = [i for i in range(n) if c[i] != want[i]][:5]
    sys.exit(f"labels differ in {n - same} points (first {bad})")
