"""The observation encoder for inference: oneDNN convolutions with pre-packed weights and the
ReLU / residual add fused into them.

The eager encoder (`SigmaNetwork.encoder`) reorders every convolution's weights into oneDNN's
blocked layout on every call and runs each ReLU and residual add as a separate pass over the
feature maps. At inference the weights do not change, so `PackedEncoder` reorders them once and
calls oneDNN's fused convolution (`torch.ops.mkldnn._convolution_pointwise`, the kernel
PyTorch's own compiler emits for frozen CPU graphs): conv + ReLU, and conv + residual add +
ReLU for the second convolution of each residual block.

In float32 the result is the eager encoder's, bit for bit, as far as it was checked
(`tests/policy/test_packed.py`, `benchmarks/bench_policy.py`); the kernels and the order of
the additions are the same, only the weight reorder and the elementwise passes are gone. In
bfloat16 it matches the eager bfloat16 encoder to bfloat16 rounding (the fused add rounds
once instead of twice).

Where this PyTorch build has no oneDNN, or no bfloat16 support in it, or the private op
refuses a trial image (its signature is not a public promise), `PackedEncoder.build` returns
None and callers use the eager encoder.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from torch import nn

from .network import ResBlock

# Images per call the weights are packed for; the packed weights serve any batch size.
PACK_BATCH = 128


@dataclass(frozen=True)
class _Conv:
    weight: torch.Tensor  # oneDNN-packed
    bias: torch.Tensor
    padding: list[int]


def onednn_available(dtype: torch.dtype) -> bool:
    """Whether the fused, pre-packed convolution can run here in `dtype`."""
    if not torch.backends.mkldnn.is_available():
        return False
    ops = torch.ops.mkldnn
    if not (hasattr(ops, "_convolution_pointwise") and hasattr(ops, "_reorder_convolution_weight")):
        return False
    if dtype == torch.bfloat16:
        return bool(ops._is_mkldnn_bf16_supported())
    return dtype == torch.float32


class PackedEncoder:
    """`encoder`'s forward with pre-packed weights: (M, C, k, k) float -> (M, stalk) float32.

    A snapshot of the weights: build a new one after the network's weights change.
    """

    def __init__(self, encoder: nn.Sequential, dtype: torch.dtype, fov: int) -> None:
        layers = list(encoder)
        shape_ok = (len(layers) >= 5 and isinstance(layers[0], nn.Conv2d)
                    and isinstance(layers[1], nn.ReLU)
                    and all(isinstance(m, ResBlock) for m in layers[2:-3])
                    and isinstance(layers[-3], nn.Conv2d) and isinstance(layers[-2], nn.ReLU)
                    and isinstance(layers[-1], nn.Flatten))
        if not shape_ok:
            raise ValueError("PackedEncoder expects conv, ReLU, residual blocks, conv, ReLU, "
                             f"flatten; got {[type(m).__name__ for m in layers]}")
        self.dtype = dtype
        first, last = layers[0], layers[-3]
        inner = fov - first.kernel_size[0] + 1
        wide = (PACK_BATCH, first.out_channels, inner, inner)
        self.first = self._pack(first, (PACK_BATCH, first.in_channels, fov, fov))
        self.blocks = [(self._pack(b.conv1, wide), self._pack(b.conv2, wide))
                       for b in layers[2:-3]]
        self.last = self._pack(last, wide)

    @classmethod
    def build(cls, encoder: nn.Sequential, dtype: torch.dtype, fov: int) -> PackedEncoder | None:
        """A packed encoder, or None where oneDNN cannot run it in `dtype` here (missing, or
        its private fused-convolution op refuses a trial image: another PyTorch version)."""
        if not onednn_available(dtype):
            return None
        packed = cls(encoder, dtype, fov)
        try:
            packed(torch.zeros(1, encoder[0].in_channels, fov, fov))
        except (RuntimeError, TypeError) as exc:
            warnings.warn(f"oneDNN's fused convolution failed ({type(exc).__name__}: {exc}); "
                          f"using the eager encoder", RuntimeWarning, stacklevel=2)
            return None
        return packed

    def _pack(self, conv: nn.Conv2d, input_shape: tuple[int, ...]) -> _Conv:
        if conv.groups != 1 or conv.stride != (1, 1) or conv.dilation != (1, 1):
            raise ValueError(f"PackedEncoder supports plain convolutions only, got {conv}")
        weight = conv.weight.detach().to(self.dtype, copy=True).contiguous()
        padding = list(conv.padding)
        packed = torch.ops.mkldnn._reorder_convolution_weight(
            weight, padding, [1, 1], [1, 1], 1, list(input_shape))
        bias = (conv.bias.detach() if conv.bias is not None
                else torch.zeros(conv.out_channels)).to(self.dtype, copy=True)
        return _Conv(packed, bias, padding)

    @staticmethod
    def _conv_relu(x: torch.Tensor, c: _Conv) -> torch.Tensor:
        return torch.ops.mkldnn._convolution_pointwise(
            x, c.weight, c.bias, c.padding, [1, 1], [1, 1], 1, "relu", [None], "")

    @staticmethod
    def _conv_add_relu(x: torch.Tensor, residual: torch.Tensor, c: _Conv) -> torch.Tensor:
        return torch.ops.mkldnn._convolution_pointwise.binary(
            x, residual, c.weight, c.bias, c.padding, [1, 1], [1, 1], 1, "add", None, "relu",
            [None], "")

    @torch.inference_mode()
    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        x = images.to(self.dtype).contiguous(memory_format=torch.channels_last)
        x = self._conv_relu(x, self.first)
        for conv1, conv2 in self.blocks:
            x = self._conv_add_relu(self._conv_relu(x, conv1), x, conv2)
        return self._conv_relu(x, self.last).flatten(1).to(torch.float32)
