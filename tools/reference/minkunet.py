"""MinkUNet family (BasicBlock) on MinkowskiEngine, parametrised by LAYERS, PLANES and
INIT_DIM, with exactly MinkowskiEngine's module names, hence its state-dict keys
(`conv0p1s1.kernel`, `bn0.bn.weight`, `block1.0.conv1.kernel`,
`block2.0.downsample.0.kernel`, `block2.0.downsample.1.bn.running_var`, `final.kernel`,
`final.bias`, ...).

It is a re-statement of the architecture of MinkowskiEngine's examples/minkunet.py,
examples/resnet.py (ResNetBase._make_layer) and MinkowskiEngine/modules/resnet_block.py
(BasicBlock): the same modules, created in the same order, the same forward pass.
MinkUNet34C (LAYERS (2,3,4,6,2,2,2,2), PLANES (32,64,128,256,256,128,96,96), INIT_DIM 32)
with in_channels 2 and out_channels 1 is the network of the paper.
"""

import torch.nn as nn
import MinkowskiEngine as ME

LAYERS_34 = (2, 3, 4, 6, 2, 2, 2, 2)
PLANES_34C = (32, 64, 128, 256, 256, 128, 96, 96)
LAYERS_14 = (1, 1, 1, 1, 1, 1, 1, 1)


class BasicBlock(nn.Module):
    """conv1 (k3) norm1 relu conv2 (k3) norm2 (+ downsample(x) or x) relu."""

    expansion = 1

    def __init__(self, inplanes, planes, downsample=None, bn_momentum=0.1, D=3):
        super().__init__()
        self.conv1 = ME.MinkowskiConvolution(inplanes, planes, kernel_size=3, stride=1, dilation=1, dimension=D)
        self.norm1 = ME.MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.conv2 = ME.MinkowskiConvolution(planes, planes, kernel_size=3, stride=1, dilation=1, dimension=D)
        self.norm2 = ME.MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.relu = ME.MinkowskiReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        out = self.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        residual = x if self.downsample is None else self.downsample(x)
        out += residual
        return self.relu(out)


class MinkUNet(nn.Module):
    def __init__(self, in_channels=2, out_channels=1, layers=LAYERS_34, planes=PLANES_34C, init_dim=32, D=3):
        super().__init__()
        assert len(layers) == 8 and len(planes) == 8
        self.LAYERS, self.PLANES, self.INIT_DIM, self.D = tuple(layers), tuple(planes), init_dim, D
        P, L = self.PLANES, self.LAYERS

        def conv(i, o, k, s=1, bias=False):
            return ME.MinkowskiConvolution(i, o, kernel_size=k, stride=s, bias=bias, dimension=D)

        def convtr(i, o):
            return ME.MinkowskiConvolutionTranspose(i, o, kernel_size=2, stride=2, dimension=D)

        bn = ME.MinkowskiBatchNorm
        self.inplanes = init_dim
        self.conv0p1s1 = conv(in_channels, init_dim, 5)
        self.bn0 = bn(init_dim)
        self.conv1p1s2 = conv(init_dim, init_dim, 2, 2)
        self.bn1 = bn(init_dim)
        self.block1 = self._make_layer(P[0], L[0])
        self.conv2p2s2 = conv(self.inplanes, self.inplanes, 2, 2)
        self.bn2 = bn(self.inplanes)
        self.block2 = self._make_layer(P[1], L[1])
        self.conv3p4s2 = conv(self.inplanes, self.inplanes, 2, 2)
        self.bn3 = bn(self.inplanes)
        self.block3 = self._make_layer(P[2], L[2])
        self.conv4p8s2 = conv(self.inplanes, self.inplanes, 2, 2)
        self.bn4 = bn(self.inplanes)
        self.block4 = self._make_layer(P[3], L[3])
        self.convtr4p16s2 = convtr(self.inplanes, P[4])
        self.bntr4 = bn(P[4])
        self.inplanes = P[4] + P[2]
        self.block5 = self._make_layer(P[4], L[4])
        self.convtr5p8s2 = convtr(self.inplanes, P[5])
        self.bntr5 = bn(P[5])
        self.inplanes = P[5] + P[1]
        self.block6 = self._make_layer(P[5], L[5])
        self.convtr6p4s2 = convtr(self.inplanes, P[6])
        self.bntr6 = bn(P[6])
        self.inplanes = P[6] + P[0]
        self.block7 = self._make_layer(P[6], L[6])
        self.convtr7p2s2 = convtr(self.inplanes, P[7])
        self.bntr7 = bn(P[7])
        self.inplanes = P[7] + init_dim
        self.block8 = self._make_layer(P[7], L[7])
        self.final = conv(P[7], out_channels, 1, bias=True)
        self.relu = ME.MinkowskiReLU(inplace=True)

    def _make_layer(self, planes, blocks):
        downsample = None
        if self.inplanes != planes:
            downsample = nn.Sequential(
                ME.MinkowskiConvolution(self.inplanes, planes, kernel_size=1, stride=1, dimension=self.D),
                ME.MinkowskiBatchNorm(planes),
            )
        mods = [BasicBlock(self.inplanes, planes, downsample=downsample, D=self.D)]
        self.inplanes = planes
        for _ in range(1, blocks):
            mods.append(BasicBlock(self.inplanes, planes, D=self.D))
        return nn.Sequential(*mods)

    def forward(self, x, taps=None):
        """taps: optional dict; when given, intermediate tensors are stored in it."""
        def tap(name, t):
            if taps is not None:
                taps[name] = t
            return t

        out_p1 = tap("stem", self.relu(self.bn0(self.conv0p1s1(x))))
        out = self.relu(self.bn1(self.conv1p1s2(out_p1)))
        out_b1p2 = tap("block1", self.block1(out))
        out = self.relu(self.bn2(self.conv2p2s2(out_b1p2)))
        out_b2p4 = tap("block2", self.block2(out))
        out = self.relu(self.bn3(self.conv3p4s2(out_b2p4)))
        out_b3p8 = tap("block3", self.block3(out))
        out = self.relu(self.bn4(self.conv4p8s2(out_b3p8)))
        out = tap("block4", self.block4(out))
        out = self.relu(self.bntr4(self.convtr4p16s2(out)))
        out = tap("block5", self.block5(ME.cat(out, out_b3p8)))
        out = self.relu(self.bntr5(self.convtr5p8s2(out)))
        out = tap("block6", self.block6(ME.cat(out, out_b2p4)))
        out = self.relu(self.bntr6(self.convtr6p4s2(out)))
        out = tap("block7", self.block7(ME.cat(out, out_b1p2)))
        out = self.relu(self.bntr7(self.convtr7p2s2(out)))
        out = tap("block8", self.block8(ME.cat(out, out_p1)))
        return tap("final", self.final(out))


def MinkUNet34C(in_channels=2, out_channels=1):
    return MinkUNet(in_channels, out_channels, LAYERS_34, PLANES_34C, 32)


def conv_modules(net):
    """(state-dict prefix, module) of every (transposed) convolution, in creation order."""
    return [(n, m) for n, m in net.named_modules()
            if isinstance(m, (ME.MinkowskiConvolution, ME.MinkowskiConvolutionTranspose))]


def bn_modules(net):
    return [(n, m) for n, m in net.named_modules() if isinstance(m, ME.MinkowskiBatchNorm)]
