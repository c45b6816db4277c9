"""Pure-PyTorch sparse convolution with MinkowskiEngine's semantics, and the MinkUNet
family on top of it, with MinkowskiEngine's state-dict keys.

Why: MinkowskiEngine builds CPU-only on this machine and not at all for recent CUDA
stacks; this backend trains anywhere PyTorch runs, and its semantics are checked against
the MinkowskiEngine golden fixtures (tests/fixtures/minkowski) and so against the Rust
float path, which is checked against the same fixtures.

Semantics (REFERENCE.md section 3):
- coordinates are integer voxel indices (N x 3) plus a batch index; a tensor has a stride s;
- sub-manifold conv (k odd) at stride s: out coords = in coords, offset of kernel index
  j = ix + n (iy + n iz) is ((ix - n//2) s, (iy - n//2) s, (iz - n//2) s);
- k2 s2 conv: out coords = unique(floor(c / 2s) * 2s), input of (out, j) = out + (ix, iy, iz) s;
- transposed k2 s2: out coords = the cached finer coordinate set; fine voxel f takes its
  parent p = floor(f / 2s) * 2s through kernel index of (f - p) / s;
- kernel tensors [K, C_in, C_out] ([C_in, C_out] for k1), final bias [1, C_out];
- BN = torch BatchNorm1d inside a module named `bn` (keys `<name>.bn.weight`, ...).
"""

import math

import torch
import torch.nn as nn

_OFF = 1 << 20  # coordinate offset for packing: |c| < 2^20 voxel units


def pack(b, c):
    """(batch, coords) -> int64 keys, 20 bits per axis after offsetting, batch above."""
    c = c.to(torch.int64) + _OFF
    return (((b.to(torch.int64) << 21 | c[:, 0]) << 21 | c[:, 1]) << 21) | c[:, 2]


def kernel_offsets(n, s):
    """ME order: j = ix + n (iy + n iz), x fastest."""
    r = torch.arange(n, dtype=torch.int64)
    a = (r - n // 2) * s if n % 2 == 1 else r * s
    iz, iy, ix = torch.meshgrid(a, a, a, indexing="ij")
    return torch.stack([ix.reshape(-1), iy.reshape(-1), iz.reshape(-1)], 1)


class CoordSet:
    """One coordinate set (a tensor stride level): batch index, coords, sorted keys."""

    def __init__(self, b, c, stride):
        self.b, self.c, self.stride = b, c, stride
        self.keys = pack(b, c)
        self.sorted, self.order = torch.sort(self.keys)
        self._maps = {}

    def __len__(self):
        return self.c.shape[0]

    def lookup(self, b, c):
        """Index of each (b, c) in this set, -1 where absent."""
        q = pack(b, c)
        pos = torch.searchsorted(self.sorted, q).clamp(max=max(len(self) - 1, 0))
        hit = self.sorted[pos] == q
        return torch.where(hit, self.order[pos], torch.full_like(pos, -1))

    def coarser(self):
        s2 = self.stride * 2
        c = torch.div(self.c, s2, rounding_mode="floor") * s2
        keys = pack(self.b, c)
        # first-occurrence order (deterministic; order does not change results)
        uniq, inv = torch.unique(keys, return_inverse=True)
        first = torch.full((uniq.shape[0],), len(self), dtype=torch.int64)
        first.scatter_reduce_(0, inv, torch.arange(len(self)), reduce="amin")
        sel = torch.sort(first).values
        return CoordSet(self.b[sel], c[sel], s2)

    def submanifold_map(self, n):
        """List over kernel offsets of (in_idx, out_idx) pairs."""
        key = ("sub", n)
        if key not in self._maps:
            pairs = []
            for o in kernel_offsets(n, self.stride):
                idx = self.lookup(self.b, self.c + o)
                out = torch.nonzero(idx >= 0).squeeze(1)
                pairs.append((idx[out], out))
            self._maps[key] = pairs
        return self._maps[key]


def down_map(fine, coarse):
    pairs = []
    for o in kernel_offsets(2, fine.stride):
        idx = fine.lookup(coarse.b, coarse.c + o)
        out = torch.nonzero(idx >= 0).squeeze(1)
        pairs.append((idx[out], out))
    return pairs


def up_map(coarse, fine):
    """Transposed: pairs (coarse index, fine index) per kernel offset."""
    s2 = coarse.stride
    parent = torch.div(fine.c, s2, rounding_mode="floor") * s2
    rel = torch.div(fine.c - parent, fine.stride, rounding_mode="floor")
    j = rel[:, 0] + 2 * (rel[:, 1] + 2 * rel[:, 2])
    pidx = coarse.lookup(fine.b, parent)
    pairs = []
    for k in range(8):
        sel = torch.nonzero((j == k) & (pidx >= 0)).squeeze(1)
        pairs.append((pidx[sel], sel))
    return pairs


def apply_pairs(x, kernel, pairs, n_out):
    """out[o] += x[i] @ kernel[j] over the pairs of every offset j."""
    out = x.new_zeros((n_out, kernel.shape[-1]))
    for j, (i, o) in enumerate(pairs):
        if i.numel():
            out.index_add_(0, o, x[i] @ kernel[j])
    return out


class SparseTensor:
    def __init__(self, F, cs):
        self.F, self.cs = F, cs


class Conv(nn.Module):
    """MinkowskiConvolution(in, out, kernel_size, stride in {1, 2}, bias)."""

    def __init__(self, cin, cout, k, stride=1, bias=False, transpose=False):
        super().__init__()
        self.k, self.stride, self.transpose = k, stride, transpose
        kv = k ** 3
        shape = (kv, cin, cout) if kv > 1 else (cin, cout)
        self.kernel = nn.Parameter(torch.empty(shape))
        # ME's reset_parameters: uniform(-1/sqrt(n), 1/sqrt(n)), n = in * kernel volume
        # (transposed: out * kernel volume)
        fan = (cout if transpose else cin) * kv
        bound = 1.0 / math.sqrt(fan)
        nn.init.uniform_(self.kernel, -bound, bound)
        self.bias = nn.Parameter(torch.zeros(1, cout).uniform_(-bound, bound)) if bias else None

    def forward(self, x, target=None):
        if self.k == 1:
            out = x.F @ self.kernel
            cs = x.cs
        elif self.transpose:
            cs = target
            out = apply_pairs(x.F, self.kernel, up_map(x.cs, cs), len(cs))
        elif self.stride == 2:
            cs = target if target is not None else x.cs.coarser()
            out = apply_pairs(x.F, self.kernel, down_map(x.cs, cs), len(cs))
        else:
            cs = x.cs
            out = apply_pairs(x.F, self.kernel, cs.submanifold_map(self.k), len(cs))
        if self.bias is not None:
            out = out + self.bias
        return SparseTensor(out, cs)


class BN(nn.Module):
    """MinkowskiBatchNorm: the torch BatchNorm1d lives in `.bn` (state-dict keys)."""

    def __init__(self, c, momentum=0.1):
        super().__init__()
        self.bn = nn.BatchNorm1d(c, momentum=momentum)

    def forward(self, x):
        return SparseTensor(self.bn(x.F), x.cs)


def relu(x):
    return SparseTensor(torch.relu(x.F), x.cs)


class BasicBlock(nn.Module):
    def __init__(self, inplanes, planes, downsample=None):
        super().__init__()
        self.conv1 = Conv(inplanes, planes, 3)
        self.norm1 = BN(planes)
        self.conv2 = Conv(planes, planes, 3)
        self.norm2 = BN(planes)
        self.downsample = downsample

    def forward(self, x):
        out = relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        res = x if self.downsample is None else self.downsample[1](self.downsample[0](x))
        return relu(SparseTensor(out.F + res.F, out.cs))


class Seq(nn.ModuleList):
    def forward(self, x):
        for m in self:
            x = m(x)
        return x


class MinkUNet(nn.Module):
    """MinkUNet (BasicBlock) with ME's module names; forward takes coords + features."""

    def __init__(self, in_channels=2, out_channels=1, layers=(2, 3, 4, 6, 2, 2, 2, 2),
                 planes=(32, 64, 128, 256, 256, 128, 96, 96), init_dim=32):
        super().__init__()
        P, L = planes, layers
        self.layers, self.planes, self.init_dim = tuple(L), tuple(P), init_dim
        self.inplanes = init_dim
        self.conv0p1s1 = Conv(in_channels, init_dim, 5)
        self.bn0 = BN(init_dim)
        self.conv1p1s2 = Conv(init_dim, init_dim, 2, 2)
        self.bn1 = BN(init_dim)
        self.block1 = self._make_layer(P[0], L[0])
        self.conv2p2s2 = Conv(self.inplanes, self.inplanes, 2, 2)
        self.bn2 = BN(self.inplanes)
        self.block2 = self._make_layer(P[1], L[1])
        self.conv3p4s2 = Conv(self.inplanes, self.inplanes, 2, 2)
        self.bn3 = BN(self.inplanes)
        self.block3 = self._make_layer(P[2], L[2])
        self.conv4p8s2 = Conv(self.inplanes, self.inplanes, 2, 2)
        self.bn4 = BN(self.inplanes)
        self.block4 = self._make_layer(P[3], L[3])
        self.convtr4p16s2 = Conv(self.inplanes, P[4], 2, 2, transpose=True)
        self.bntr4 = BN(P[4])
        self.inplanes = P[4] + P[2]
        self.block5 = self._make_layer(P[4], L[4])
        self.convtr5p8s2 = Conv(self.inplanes, P[5], 2, 2, transpose=True)
        self.bntr5 = BN(P[5])
        self.inplanes = P[5] + P[1]
        self.block6 = self._make_layer(P[5], L[5])
        self.convtr6p4s2 = Conv(self.inplanes, P[6], 2, 2, transpose=True)
        self.bntr6 = BN(P[6])
        self.inplanes = P[6] + P[0]
        self.block7 = self._make_layer(P[6], L[6])
        self.convtr7p2s2 = Conv(self.inplanes, P[7], 2, 2, transpose=True)
        self.bntr7 = BN(P[7])
        self.inplanes = P[7] + init_dim
        self.block8 = self._make_layer(P[7], L[7])
        self.final = Conv(P[7], out_channels, 1, bias=True)

    def _make_layer(self, planes, blocks):
        ds = None
        if self.inplanes != planes:
            ds = nn.ModuleList([Conv(self.inplanes, planes, 1), BN(planes)])
        mods = [BasicBlock(self.inplanes, planes, ds)]
        self.inplanes = planes
        for _ in range(1, blocks):
            mods.append(BasicBlock(planes, planes))
        return Seq(mods)

    def forward(self, batch_idx, coords, feats):
        """batch_idx (M,), coords (M, 3) int voxel coords (unique per batch), feats (M, C).
        Returns per-voxel logits (M, out_channels) in input order."""
        cs1 = CoordSet(batch_idx, coords, 1)
        x = SparseTensor(feats, cs1)
        out_p1 = relu(self.bn0(self.conv0p1s1(x)))
        out = relu(self.bn1(self.conv1p1s2(out_p1)))
        out_b1p2 = self.block1(out)
        out = relu(self.bn2(self.conv2p2s2(out_b1p2)))
        out_b2p4 = self.block2(out)
        out = relu(self.bn3(self.conv3p4s2(out_b2p4)))
        out_b3p8 = self.block3(out)
        out = relu(self.bn4(self.conv4p8s2(out_b3p8)))
        out = self.block4(out)
        out = relu(self.bntr4(self.convtr4p16s2(out, out_b3p8.cs)))
        out = self.block5(SparseTensor(torch.cat([out.F, out_b3p8.F], 1), out.cs))
        out = relu(self.bntr5(self.convtr5p8s2(out, out_b2p4.cs)))
        out = self.block6(SparseTensor(torch.cat([out.F, out_b2p4.F], 1), out.cs))
        out = relu(self.bntr6(self.convtr6p4s2(out, out_b1p2.cs)))
        out = self.block7(SparseTensor(torch.cat([out.F, out_b1p2.F], 1), out.cs))
        out = relu(self.bntr7(self.convtr7p2s2(out, out_p1.cs)))
        out = self.block8(SparseTensor(torch.cat([out.F, out_p1.F], 1), out.cs))
        return self.final(out).F


def quantize(points, voxel, batch=None):
    """The authors' quantisation: coords = floor(points(float64) / v); features averaged
    per voxel (UNWEIGHTED_AVERAGE). Returns (batch_idx, vcoords, inverse)."""
    p = torch.as_tensor(points, dtype=torch.float64)
    c = torch.floor(p / voxel).to(torch.int64)
    b = torch.zeros(c.shape[0], dtype=torch.int64) if batch is None else torch.as_tensor(batch)
    keys = pack(b, c)
    uniq, inv = torch.unique(keys, return_inverse=True)
    first = torch.full((uniq.shape[0],), c.shape[0], dtype=torch.int64)
    first.scatter_reduce_(0, inv, torch.arange(c.shape[0]), reduce="amin")
    return b[first], c[first], inv


def average(feats, inv, m):
    f = torch.as_tensor(feats, dtype=torch.float32)
    s = torch.zeros((m, f.shape[1]), dtype=torch.float32).index_add(0, inv, f)
    n = torch.zeros(m, dtype=torch.float32).index_add(0, inv, torch.ones(f.shape[0]))
    return s / n[:, None]
