"""MinkowskiEngine helpers shared by make_me_goldens.py and bench_minkowski.py:
the authors' input pipeline, synthetic weights, BN calibration, kernel-map pair counts."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import trav_ref as tr  # noqa: E402,F401  (OMP_NUM_THREADS=1 by default)

import numpy as np  # noqa: E402
import torch  # noqa: E402
import MinkowskiEngine as ME  # noqa: E402

import minkunet  # noqa: E402
import synthetic_weights as sw  # noqa: E402


def make_field(points32, feats32, voxel):
    """The authors' path (dataloader2f + ME.utils.batch_sparse_collate + TensorField):
    coords = points (float64) / voxel in numpy; sparse_collate floors them in float64
    (torch.floor on the float64 tensor) and stores int32 with the batch index 0 first;
    TensorField(UNWEIGHTED_AVERAGE, SPEED_OPTIMIZED) inserts them (as float32, exact
    integers) into the coordinate manager."""
    coords = np.asarray(points32, dtype=np.float64) / voxel
    bcoords, bfeats = ME.utils.sparse_collate([coords], [np.asarray(feats32, dtype=np.float32)])
    field = ME.TensorField(
        bfeats.to(dtype=torch.float32),
        coordinates=bcoords,
        quantization_mode=ME.SparseTensorQuantizationMode.UNWEIGHTED_AVERAGE,
        minkowski_algorithm=ME.MinkowskiAlgorithm.SPEED_OPTIMIZED,
        device="cpu",
    )
    return field, bcoords


def make_field_f32coords(points32, feats32, voxel):
    """Variant: float coordinates handed to ME (batched_coordinates dtype float32), which
    rounds p64 / v to float32 and floors inside ME."""
    coords = np.asarray(points32, dtype=np.float64) / voxel
    bcoords = ME.utils.batched_coordinates([coords], dtype=torch.float32)
    field = ME.TensorField(
        torch.from_numpy(np.asarray(feats32, dtype=np.float32)),
        coordinates=bcoords,
        quantization_mode=ME.SparseTensorQuantizationMode.UNWEIGHTED_AVERAGE,
        minkowski_algorithm=ME.MinkowskiAlgorithm.SPEED_OPTIMIZED,
        device="cpu",
    )
    return field


def set_synthetic_kernels(net, gain=sw.GAIN):
    """Every `*.kernel` tensor of the state dict from the PRNG spec (SYNTHETIC_WEIGHTS.md)."""
    sd = net.state_dict()
    with torch.no_grad():
        for k, v in sd.items():
            if k.endswith(".kernel"):
                v.copy_(torch.from_numpy(sw.kernel(k, tuple(v.shape), gain)))


def calibrate_bn(net, sinput, seed, sinput_again, final_bias_range=0.3):
    """Sets every BatchNorm's (weight, bias, running_mean, running_var) from the real
    statistics of its input on this sample, perturbed, in forward order (eval mode, so
    each BN is calibrated on what the eval-mode network really feeds it):
      weight ~ U(0.5, 1.5), bias ~ U(-0.3, 0.3),
      running_mean = batch_mean + U(-0.5, 0.5) * batch_std,
      running_var  = max(batch_var, 1e-3) * 2^U(-1, 1)     (factor in [0.5, 2]);
    final.bias = -mean(logits with final.bias = 0) + U(-0.3, 0.3) (one more forward on
    sinput_again(), a fresh sparse tensor of the same input). numpy default_rng(seed);
    draws per BN in forward order: weight, bias, mean perturbation, var exponent (C each),
    then the final.bias draw."""
    rng = np.random.default_rng(seed)
    hooks = []

    def pre(mod, args):
        F = args[0].F.detach().double().numpy()
        C = F.shape[1]
        mean = F.mean(0)
        var = F.var(0)
        w = rng.uniform(0.5, 1.5, C)
        b = rng.uniform(-0.3, 0.3, C)
        dm = rng.uniform(-0.5, 0.5, C)
        e = rng.uniform(-1.0, 1.0, C)
        rm = mean + dm * np.sqrt(var)
        rv = np.maximum(var, 1e-3) * np.power(2.0, e)
        bn = mod.bn
        with torch.no_grad():
            bn.weight.copy_(torch.from_numpy(w.astype(np.float32)))
            bn.bias.copy_(torch.from_numpy(b.astype(np.float32)))
            bn.running_mean.copy_(torch.from_numpy(rm.astype(np.float32)))
            bn.running_var.copy_(torch.from_numpy(rv.astype(np.float32)))

    for _, m in minkunet.bn_modules(net):
        hooks.append(m.register_forward_pre_hook(pre))
    net.eval()
    with torch.no_grad():
        net(sinput)
    for h in hooks:
        h.remove()
    # final.bias centres the logits (else ReLU features times random weights give a
    # logit mean far from 0 and most probabilities on one side of 0.5):
    # final.bias = -mean(logits with zero bias) + U(-0.3, 0.3), computed in float64.
    with torch.no_grad():
        net.final.bias.zero_()
        lg = net(sinput_again()).F.double().numpy()
        fb = -lg.mean(0) + rng.uniform(-final_bias_range, final_bias_range, lg.shape[1])
        net.final.bias.copy_(torch.from_numpy(fb.reshape(tuple(net.final.bias.shape)).astype(np.float32)))


def bn_and_bias_state(net):
    """Every BN tensor (including num_batches_tracked) and final.bias."""
    return {k: v.detach().clone() for k, v in net.state_dict().items()
            if ".bn." in k or k == "final.bias"}


def kernel_offsets(n, s):
    """ME's offsets for kernel size n at tensor stride s, kernel index k = ix + n(iy + n iz)."""
    r = np.arange(n)
    a = (r - n // 2) * s if n % 2 == 1 else r * s
    ox, oy, oz = np.meshgrid(a, a, a, indexing="ij")
    # k = ix + n*(iy + n*iz): x fastest
    return np.stack([ox.transpose(2, 1, 0).ravel(), oy.transpose(2, 1, 0).ravel(),
                     oz.transpose(2, 1, 0).ravel()], axis=1)


def _keys(c):
    c = c.astype(np.int64) + (1 << 20)
    return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]


def count_pairs(in_c, out_c, n, in_stride, out_stride, transpose):
    """Kernel-map pairs of a conv between coordinate sets (M x 3 int, no batch column)."""
    if n == 1:
        return len(out_c)
    if not transpose:
        offs = kernel_offsets(n, in_stride)
        base, target = out_c, in_c  # input = out + offset
        sign = 1
    else:
        offs = kernel_offsets(n, out_stride)
        base, target = out_c, in_c  # out = in + offset  =>  in = out - offset
        sign = -1
    tk = np.sort(_keys(target))
    total = 0
    for o in offs:
        q = _keys(base + sign * o)
        pos = np.searchsorted(tk, q)
        pos[pos >= len(tk)] = 0
        total += int(np.count_nonzero(tk[pos] == q))
    return total


def record_convs(net):
    """Registers hooks recording, per conv, input/output coordinates and strides.
    Returns (records list, remove function)."""
    recs = []
    hooks = []

    def mk(name, m):
        def hook(mod, args, out):
            x = args[0]
            recs.append({
                "name": name,
                "transpose": isinstance(mod, ME.MinkowskiConvolutionTranspose),
                "kernel_size": int(mod.kernel_generator.kernel_size[0]),
                "c_in": int(mod.in_channels),
                "c_out": int(mod.out_channels),
                "in_stride": int(x.tensor_stride[0]),
                "out_stride": int(out.tensor_stride[0]),
                "in_C": x.C[:, 1:].numpy().copy(),
                "out_C": out.C[:, 1:].numpy().copy(),
            })
        return hook

    for name, m in minkunet.conv_modules(net):
        hooks.append(m.register_forward_hook(mk(name, m)))

    def remove():
        for h in hooks:
            h.remove()

    return recs, remove


def conv_pair_table(recs):
    rows = []
    for r in recs:
        p = count_pairs(r["in_C"], r["out_C"], r["kernel_size"], r["in_stride"], r["out_stride"], r["transpose"])
        rows.append({"name": r["name"], "kernel_size": r["kernel_size"], "transpose": r["transpose"],
                     "in_stride": r["in_stride"], "out_stride": r["out_stride"],
                     "n_in": int(len(r["in_C"])), "n_out": int(len(r["out_C"])),
                     "c_in": r["c_in"], "c_out": r["c_out"], "pairs": p,
                     "macs": p * r["c_in"] * r["c_out"]})
    return rows
