"""Writes the small `.pth` fixtures of `tests/tests/suite/weights_import.rs` into
`tests/fixtures/weights/`, with `expected.json` holding every tensor's shape and values as
torch itself reads them back (`torch.load`), so the Rust reader is checked against torch.

Run from the repository root with a Python that has torch (no MinkowskiEngine needed):

    .venv-ref/bin/python tools/weights-fixtures/make_pth_fixtures.py

Deterministic: fixed seeds, and the zip entries torch writes carry no timestamps that
matter to the reader. Every file stays far below 200 kB.
"""

import collections
import io
import json
import os
import zipfile

import torch

OUT = os.path.join("tests", "fixtures", "weights")


def module_with(tensors):
    """A real nn.Module tree whose state_dict() has exactly these keys (parameters for
    `kernel`/`weight`/`bias`, buffers otherwise), so the pickle carries the `_metadata`
    attribute and the layout `model.state_dict()` produces."""
    root = torch.nn.Module()
    for key, t in tensors.items():
        *path, leaf = key.split(".")
        m = root
        for part in path:
            if part not in m._modules:
                m.add_module(part, torch.nn.Module())
            m = m._modules[part]
        if leaf in ("kernel", "weight", "bias"):
            m.register_parameter(leaf, torch.nn.Parameter(t, requires_grad=True))
        else:
            m.register_buffer(leaf, t)
    return root


def expected_of(sd, summary=False):
    """Shape, dtype and values of every tensor; with `summary`, the first 4 values and the
    float64 sum of the values (as f32) instead of all values, to keep the file small."""
    out = {}
    for k, t in sd.items():
        if not isinstance(t, torch.Tensor):
            continue
        flat = t.detach().to(torch.float32).to(torch.float64).reshape(-1)
        e = {"dtype": str(t.dtype).replace("torch.", ""), "shape": list(t.shape)}
        if summary:
            e["first"] = flat[:4].tolist()
            e["sum"] = float(flat.sum())
        else:
            e["data"] = flat.tolist()
        out[k] = e
    return out


def tiny_tensors(dtype):
    g = torch.Generator().manual_seed(7)
    return collections.OrderedDict(
        [
            ("conv0p1s1.kernel", (torch.randn(8, 2, 3, generator=g) * 0.5).to(dtype)),
            ("bn0.bn.weight", (1 + 0.1 * torch.randn(3, generator=g)).to(dtype)),
            ("bn0.bn.bias", (0.1 * torch.randn(3, generator=g)).to(dtype)),
            ("bn0.bn.running_mean", (torch.randn(3, generator=g) * 4).to(dtype)),
            ("bn0.bn.running_var", (torch.rand(3, generator=g) * 9 + 0.5).to(dtype)),
            ("bn0.bn.num_batches_tracked", torch.tensor(1234, dtype=torch.int64)),
            ("final.kernel", torch.randn(3, 1, generator=g).to(dtype)),
            ("final.bias", torch.tensor([[-0.25]], dtype=dtype)),
        ]
    )


def save(obj, name, **kw):
    path = os.path.join(OUT, name)
    torch.save(obj, path, **kw)
    return path


def main():
    os.makedirs(OUT, exist_ok=True)
    expected = {}

    # f32, as model.state_dict() writes it.
    sd = module_with(tiny_tensors(torch.float32)).state_dict()
    save(sd, "tiny_f32.pth")
    expected["tiny_f32.pth"] = expected_of(sd)

    # f16, bf16 and f64 storages.
    for dt, name in [(torch.float16, "tiny_f16.pth"), (torch.bfloat16, "tiny_bf16.pth"), (torch.float64, "tiny_f64.pth")]:
        sd = module_with(tiny_tensors(dt)).state_dict()
        save(sd, name)
        expected[name] = expected_of(sd)

    # Non-contiguous views sharing one storage, with offsets: a transpose, a strided slice,
    # a column, a 0-dim element and an expanded (stride 0) tensor.
    base = torch.arange(24, dtype=torch.float32).reshape(2, 3, 4) * 0.5 - 3
    views = collections.OrderedDict(
        [
            ("base", base),
            ("transposed", base.transpose(0, 2)),
            ("strided", base[:, 1:, ::2]),
            ("column", base[1, :, 3]),
            ("scalar", base[1, 2, 1]),
            ("expanded", torch.tensor([1.5, -2.0]).reshape(2, 1).expand(2, 3)),
        ]
    )
    for k, v in views.items():
        if k != "base":
            assert not v.is_contiguous() or v.dim() == 0, k
    save(views, "noncontig.pth")
    expected["noncontig.pth"] = expected_of(views)

    # A training checkpoint that wraps the state dict, with other entries beside it.
    sd = module_with(tiny_tensors(torch.float32)).state_dict()
    wrapped = {"epoch": 17, "best_iou": 0.8125, "arch": "tiny", "state_dict": sd, "flags": [True, False, None]}
    save(wrapped, "wrapped.pth")
    expected["wrapped.pth"] = expected_of(sd)

    # DataParallel: every key prefixed with `module.`.
    inner = module_with(tiny_tensors(torch.float32))
    dp = torch.nn.Module()
    dp.add_module("module", inner)
    sd_dp = dp.state_dict()
    assert all(k.startswith("module.") for k in sd_dp)
    save(sd_dp, "dataparallel.pth")
    expected["dataparallel.pth"] = expected_of(inner.state_dict())

    # Pickle protocol 4 (FRAME, MEMOIZE, SHORT_BINUNICODE, STACK_GLOBAL).
    sd = module_with(tiny_tensors(torch.float32)).state_dict()
    save(sd, "tiny_proto4.pth", pickle_protocol=4)
    expected["tiny_proto4.pth"] = expected_of(sd)

    # The same archive re-zipped with deflate under another top folder name.
    buf = io.BytesIO()
    torch.save(module_with(tiny_tensors(torch.float32)).state_dict(), buf)
    buf.seek(0)
    with zipfile.ZipFile(buf) as zin, zipfile.ZipFile(os.path.join(OUT, "deflated.pth"), "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            rest = info.filename.split("/", 1)[1]
            zi = zipfile.ZipInfo("renamed_top/" + rest, date_time=(2024, 1, 1, 0, 0, 0))
            zi.compress_type = zipfile.ZIP_DEFLATED
            zout.writestr(zi, zin.read(info.filename))
    expected["deflated.pth"] = expected["tiny_f32.pth"]

    # Hostile or broken pickles inside an otherwise valid archive (CRCs correct): an opcode
    # torch never emits (INST), and a global outside the whitelist (os.system, which a
    # plain pickle.load would call).
    rewrite_pickle("tiny_f32.pth", "bad_opcode.pth", lambda pkl: pkl[:2] + b"i" + pkl[2:])
    evil = b"\x80\x02cos\nsystem\nq\x00X\x04\x00\x00\x00trueq\x01\x85q\x02Rq\x03."
    rewrite_pickle("tiny_f32.pth", "evil_global.pth", lambda pkl: evil)

    # The legacy (pre-1.6, non-zip) format, which the reader rejects with a clear error.
    save(collections.OrderedDict([("x", torch.ones(2))]), "legacy.pth", _use_new_zipfile_serialization=False)

    # A tiny custom MinkUNet (all 8 stages, one block each, downsample branches in stages
    # 2, 5, 6, 7, 8), with MinkowskiEngine's key names and shapes and BN statistics.
    layers = [1] * 8
    planes = [4, 8, 8, 8, 8, 8, 4, 4]
    init_dim, c_in, c_out = 4, 2, 1
    tensors = minkunet_tensors(layers, planes, init_dim, c_in, c_out)
    sd = module_with(tensors).state_dict()
    save(sd, "tiny_minkunet.pth")
    expected["tiny_minkunet.pth"] = expected_of(sd, summary=True)
    expected["tiny_minkunet.pth"]["__config__"] = {
        "layers": layers, "planes": planes, "init_dim": init_dim, "in_channels": c_in, "out_channels": c_out,
    }

    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=None, sort_keys=True)
        f.write("\n")


def rewrite_pickle(src, dst, edit):
    """Copies archive `src` to `dst` with data.pkl replaced by edit(data.pkl)."""
    with zipfile.ZipFile(os.path.join(OUT, src)) as zin, zipfile.ZipFile(os.path.join(OUT, dst), "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename.endswith("/data.pkl"):
                data = edit(data)
            zi = zipfile.ZipInfo(info.filename.replace(src[:-4], dst[:-4], 1), date_time=(2024, 1, 1, 0, 0, 0))
            zout.writestr(zi, data)


def minkunet_tensors(layers, planes, init_dim, c_in, c_out):
    """State-dict order of MinkowskiEngine's MinkUNet (BasicBlock), see
    tools/reference/minkunet.py."""
    g = torch.Generator().manual_seed(11)
    t = collections.OrderedDict()

    def conv(name, k, i, o):
        shape = (i, o) if k == 1 else (k, i, o)
        t[name + ".kernel"] = torch.randn(*shape, generator=g) * (1.0 / (k * i) ** 0.5)

    def bn(name, c):
        t[name + ".bn.weight"] = 1 + 0.1 * torch.randn(c, generator=g)
        t[name + ".bn.bias"] = 0.1 * torch.randn(c, generator=g)
        t[name + ".bn.running_mean"] = torch.randn(c, generator=g)
        t[name + ".bn.running_var"] = torch.rand(c, generator=g) * 2 + 0.5
        t[name + ".bn.num_batches_tracked"] = torch.tensor(100, dtype=torch.int64)

    def stage(s, inplanes):
        p = planes[s - 1]
        for b in range(layers[s - 1]):
            i = inplanes if b == 0 else p
            conv(f"block{s}.{b}.conv1", 27, i, p)
            bn(f"block{s}.{b}.norm1", p)
            conv(f"block{s}.{b}.conv2", 27, p, p)
            bn(f"block{s}.{b}.norm2", p)
            if b == 0 and i != p:
                conv(f"block{s}.{b}.downsample.0", 1, i, p)
                bn(f"block{s}.{b}.downsample.1", p)
        return p

    conv("conv0p1s1", 125, c_in, init_dim)
    bn("bn0", init_dim)
    x = init_dim
    skips = [init_dim]
    for s in range(1, 5):
        conv(f"conv{s}p{2 ** (s - 1)}s2", 8, x, x)
        bn(f"bn{s}", x)
        x = stage(s, x)
        skips.append(x)
    for s in range(4, 8):
        conv(f"convtr{s}p{2 ** (8 - s)}s2", 8, x, planes[s])
        bn(f"bntr{s}", planes[s])
        x = stage(s + 1, planes[s] + skips[7 - s])
    conv("final", 1, x, c_out)
    t["final.bias"] = torch.randn(1, c_out, generator=g) * 0.1
    return t


if __name__ == "__main__":
    main()
