"""Deterministic synthetic convolution kernels (spec: SYNTHETIC_WEIGHTS.md).

For a kernel tensor with state-dict key K and MinkowskiEngine shape S (row-major),
element i (flat index) is

    seed = fnv1a64(K as UTF-8 bytes)
    h    = splitmix64(seed ^ (i * 0x9E3779B97F4A7C15 mod 2^64))
    u    = (h >> 11) * 2^-53                                 # in [0, 1)
    w    = f32( ((2u - 1) * sqrt(3 / fan_in)) * GAIN )       # float64, then one rounding
    fan_in = kernel_volume * C_in   (S = [K_vol, C_in, C_out], or [C_in, C_out] => K_vol 1)

Only numpy; no torch needed.
"""

import numpy as np

GAIN = 2.0  # a power of two: the multiplication by GAIN is exact in float64
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
M64 = (1 << 64) - 1


def fnv1a64(data: bytes) -> int:
    h = FNV_OFFSET
    for b in data:
        h ^= b
        h = (h * FNV_PRIME) & M64
    return h


def splitmix64(x):
    """x: numpy uint64 array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        x = x + GOLDEN
        z = x
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def fan_in_of(shape):
    shape = tuple(int(s) for s in shape)
    if len(shape) == 3:
        return shape[0] * shape[1]
    if len(shape) == 2:
        return shape[0]
    raise ValueError(f"unexpected kernel shape {shape}")


def kernel(key: str, shape, gain: float = GAIN) -> np.ndarray:
    n = int(np.prod(shape))
    seed = np.uint64(fnv1a64(key.encode("utf-8")))
    with np.errstate(over="ignore"):
        i = np.arange(n, dtype=np.uint64)
        h = splitmix64(seed ^ (i * GOLDEN))
    u = (h >> np.uint64(11)).astype(np.float64) * (2.0 ** -53)
    scale = np.sqrt(3.0 / float(fan_in_of(shape)))
    w = ((2.0 * u - 1.0) * scale) * gain
    return w.astype(np.float32).reshape(tuple(int(s) for s in shape))


def _self_test():
    # Reference values (also listed in SYNTHETIC_WEIGHTS.md) for the Rust port.
    assert fnv1a64(b"") == 0xCBF29CE484222325
    assert fnv1a64(b"a") == 0xAF63DC4C8601EC8C
    # splitmix64(0) is the first output of the splitmix64 generator seeded with 0.
    assert int(splitmix64(np.array([0], dtype=np.uint64))[0]) == 0xE220A8397B1DCDAF


_self_test()


def test_vectors(state_shapes, first=4):
    """[(key, shape)] -> list of dicts with fan_in, seed, the first `first` and the last
    element (flat index, h, f32 bits, value) and the float64 sum of all float32 values."""
    out = []
    for key, shape in state_shapes:
        w = kernel(key, shape).ravel()
        seed = fnv1a64(key.encode("utf-8"))
        idx = list(range(min(first, w.size))) + [w.size - 1]
        with np.errstate(over="ignore"):
            hs = splitmix64(np.uint64(seed) ^ (np.array(idx, dtype=np.uint64) * GOLDEN))
        out.append({
            "key": key, "shape": list(shape), "fan_in": fan_in_of(shape), "fnv1a64": "0x%016x" % seed,
            "elements": [{"i": int(i), "h": "0x%016x" % int(h), "f32_bits": "0x%08x" % int(w[i:i + 1].view(np.uint32)[0]),
                          "value": float(w[i])} for i, h in zip(idx, hs)],
            "sum_f64": float(w.astype(np.float64).sum()),
        })
    return out


if __name__ == "__main__":
    # Writes tools/reference/synthetic_kernels_34c.json: every MinkUNet34C(2, 1) kernel
    # key with its shape, fan_in, test elements and sum (needs MinkowskiEngine for the
    # shapes).  Usage: .venv-ref/bin/python tools/reference/synthetic_weights.py
    import json
    import os
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import minkunet

    net = minkunet.MinkUNet34C(2, 1)
    shapes = [(k, tuple(v.shape)) for k, v in net.state_dict().items() if k.endswith(".kernel")]
    doc = {"gain": GAIN, "architecture": "MinkUNet34C(in=2, out=1)", "n_kernels": len(shapes),
           "n_kernel_elements": int(sum(int(np.prod(s)) for _, s in shapes)),
           "kernels": test_vectors(shapes)}
    p = os.path.join(os.path.dirname(os.path.abspath(__file__)), "synthetic_kernels_34c.json")
    with open(p, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print("wrote", p, len(shapes), "kernels", doc["n_kernel_elements"], "elements")
