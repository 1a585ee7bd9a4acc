"""Building blocks of OANet and FN-Net.

Features are ``(B, C, N)`` tensors: batch, channels, correspondences (or clusters). Every layer is a 1x1
convolution or a normalization over ``N``, so all of them are permutation-equivariant in ``N``. Layers that
see the correspondences of a padded batch take a ``mask`` ``(B, N)`` (``True`` for a real correspondence): a
padded entry then has no effect on any real one, in training and in evaluation.
"""

from __future__ import annotations

from typing import Literal, Optional

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "ContextNorm",
    "DiffPool",
    "DiffUnpool",
    "FilteringNoiseBlock",
    "MaskedBatchNorm",
    "OAFilter",
    "PointwiseConv",
    "PointCN",
    "Shrinkage",
    "SoftThresholdForm",
    "context_norm",
    "soft_threshold",
]

SoftThresholdForm = Literal["linear", "quadratic"]

#: OANet's instance-norm epsilon.
CONTEXT_NORM_EPS = 1e-3


def _statistics_dtype(dtype: torch.dtype) -> torch.dtype:
    """Means and variances of 16-bit features are taken in float32: their sums and squares overflow float16."""
    return torch.promote_types(dtype, torch.float32)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor, dims: tuple[int, ...]) -> torch.Tensor:
    weight = mask.to(x.dtype)
    count = weight.sum(dim=dims, keepdim=True).clamp_min(1.0)
    return (x * weight).sum(dim=dims, keepdim=True) / count


def context_norm(x: torch.Tensor, mask: Optional[torch.Tensor] = None, eps: float = CONTEXT_NORM_EPS) -> torch.Tensor:
    r"""Context normalization: each channel of each pair to zero mean and unit variance over its correspondences.

    Instance normalization without affine parameters (biased variance, as OANet). With a ``mask``, the
    statistics use the real correspondences only and padded entries come out as zero.

    Args:
        x: features.
        mask: ``True`` for real correspondences; ``None`` means all.
        eps: added to the variance.

    Shape:
        - x: :math:`(B, C, N)`
        - mask: :math:`(B, N)`
        - Output: :math:`(B, C, N)`

    Example:
        >>> y = context_norm(torch.randn(2, 4, 100))
        >>> bool(y.mean(-1).abs().max() < 1e-5)
        True
    """
    if mask is None:
        return F.instance_norm(x, eps=eps)  # accumulates 16-bit input in float32 itself
    m = mask[:, None, :]
    features = x.to(_statistics_dtype(x.dtype))
    mean = _masked_mean(features, m, (-1,))
    centred = torch.where(m, features - mean, torch.zeros_like(features))
    var = _masked_mean(centred.square(), m, (-1,))
    return (centred * torch.rsqrt(var + eps)).to(x.dtype)


class ContextNorm(nn.Module):
    r"""Module form of :func:`context_norm`.

    Shape:
        - Input: :math:`(B, C, N)`, mask :math:`(B, N)`
        - Output: :math:`(B, C, N)`

    Example:
        >>> ContextNorm()(torch.randn(2, 4, 10)).shape
        torch.Size([2, 4, 10])
    """

    def __init__(self, eps: float = CONTEXT_NORM_EPS) -> None:
        super().__init__()
        self.eps = eps

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        return context_norm(x, mask, self.eps)


class MaskedBatchNorm(nn.BatchNorm1d):
    r"""Batch normalization over batch and correspondences that ignores padded entries.

    Without a mask it is :class:`torch.nn.BatchNorm1d`. In training with a mask, mean and variance (and the
    running statistics) come from the real correspondences only; in evaluation the running statistics apply to
    every entry, padded ones included, which later masked layers ignore.

    Shape:
        - Input: :math:`(B, C, N)`, mask :math:`(B, N)`
        - Output: :math:`(B, C, N)`

    Example:
        >>> MaskedBatchNorm(4)(torch.randn(2, 4, 10), torch.ones(2, 10, dtype=torch.bool)).shape
        torch.Size([2, 4, 10])
    """

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:  # type: ignore[override]
        if mask is None or not self.training:
            return super().forward(x)
        m = mask[:, None, :]
        features = x.to(_statistics_dtype(x.dtype))
        mean = _masked_mean(features, m, (0, 2))
        centred = torch.where(m, features - mean, torch.zeros_like(features))
        var = _masked_mean(centred.square(), m, (0, 2))
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            count = mask.sum().clamp_min(2).to(features.dtype)
            momentum = 0.1 if self.momentum is None else self.momentum
            with torch.no_grad():
                self.num_batches_tracked += 1
                self.running_mean.lerp_(mean.flatten().to(self.running_mean.dtype), momentum)
                unbiased = var.flatten() * count / (count - 1)
                self.running_var.lerp_(unbiased.to(self.running_var.dtype), momentum)
        y = (features - mean) * torch.rsqrt(var + self.eps)
        if self.affine:
            y = y * self.weight[None, :, None] + self.bias[None, :, None]
        return y.to(x.dtype)


class PointwiseConv(nn.Linear):
    r"""A 1x1 convolution of ``(B, C_in, N)`` features, computed as one batched matrix product.

    The same function and initialization as :class:`torch.nn.Conv1d` with ``kernel_size=1`` (its weight without
    the kernel axis), several times faster on CPU than the convolution kernel.

    Shape:
        - Input: :math:`(B, C_{in}, N)`
        - Output: :math:`(B, C_{out}, N)`

    Example:
        >>> PointwiseConv(4, 8)(torch.randn(2, 4, 10)).shape
        torch.Size([2, 8, 10])
    """

    def forward(self, x: torch.Tensor, bias: bool = True) -> torch.Tensor:
        """``bias=False`` leaves the bias out: for callers whose next operation cancels it exactly."""
        out = torch.bmm(self.weight.to(x.dtype).expand(x.shape[0], -1, -1), x)
        if self.bias is None or not bias:
            return out
        return out.add_(self.bias.to(x.dtype)[None, :, None])  # faster than baddbmm's bias-filled output on CPU


class _NormReluConv(nn.Module):
    """Context norm (optional), batch norm, ReLU, 1x1 convolution: OANet's pre-activation unit."""

    def __init__(self, in_channels: int, out_channels: int, context: bool = True) -> None:
        super().__init__()
        self.context = context
        self.bn = MaskedBatchNorm(in_channels)
        self.conv = PointwiseConv(in_channels, out_channels)

    def fused(self, mask: Optional[torch.Tensor]) -> bool:
        """Whether :meth:`forward` takes the fused inference path (context norm, no mask, eval mode, no gradient)."""
        return self.context and mask is None and not self.training and not torch.is_grad_enabled()

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None, bias: bool = True) -> torch.Tensor:
        """``bias=False`` (fused inference only) leaves the convolution's bias out where the caller's next operation
        cancels it: a context norm, or a softmax over the correspondences."""
        if self.fused(mask):
            return self.conv(self._fused_inference(x), bias=bias)
        if self.context:
            x = context_norm(x, mask)
        return self.conv(F.relu(self.bn(x, mask)))

    def _fused_inference(self, x: torch.Tensor) -> torch.Tensor:
        """CN, BN (running statistics) and ReLU as one instance norm whose affine is the BN's, then ReLU in place.

        Equal to the unfused path to float rounding. The statistics are those of :func:`torch.nn.functional.instance_norm`
        (accumulated in float64 for float32 input, in float32 for float16 / bfloat16), with no copy of ``x`` in
        another dtype; the folded BN affine stays in float32 for half-precision input.
        """
        bn = self.bn
        dtype = torch.promote_types(x.dtype, bn.weight.dtype)
        gain = bn.weight.to(dtype) * torch.rsqrt(bn.running_var.to(dtype) + bn.eps)
        shift = bn.bias.to(dtype) - bn.running_mean.to(dtype) * gain
        return F.instance_norm(x, weight=gain, bias=shift, eps=CONTEXT_NORM_EPS).relu_()


class PointCN(nn.Module):
    r"""OANet's PointCN residual block: twice (CN, BN, ReLU, 1x1 conv), plus the input.

    A 1x1 convolution of the input takes the shortcut's place when the channel count changes.

    Args:
        in_channels: input channels :math:`C_{in}`.
        out_channels: output channels :math:`C_{out}`; ``None`` keeps :math:`C_{in}`.

    Shape:
        - Input: :math:`(B, C_{in}, N)`, mask :math:`(B, N)`
        - Output: :math:`(B, C_{out}, N)`

    Example:
        >>> PointCN(8, 16)(torch.randn(2, 8, 50)).shape
        torch.Size([2, 16, 50])
    """

    def __init__(self, in_channels: int, out_channels: Optional[int] = None) -> None:
        super().__init__()
        out_channels = in_channels if out_channels is None else out_channels
        self.shortcut = PointwiseConv(in_channels, out_channels) if out_channels != in_channels else None
        self.unit1 = _NormReluConv(in_channels, out_channels)
        self.unit2 = _NormReluConv(out_channels, out_channels)

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        # unit2 begins with a context norm, which removes a per-channel constant such as unit1's bias
        out = self.unit2(self.unit1(x, mask, bias=not self.unit2.fused(mask)), mask)
        return out + (x if self.shortcut is None else self.shortcut(x))


class DiffPool(nn.Module):
    r"""Differentiable pooling of :math:`N` correspondences into :math:`K` clusters.

    :math:`S = \mathrm{softmax}_N(\mathrm{Conv}(\mathrm{ReLU}(\mathrm{BN}(\mathrm{CN}(x)))))`, output
    :math:`x S^\top`. Padded correspondences get zero weight in every cluster.

    Shape:
        - Input: :math:`(B, C, N)`, mask :math:`(B, N)`
        - Output: :math:`(B, C, K)`

    Example:
        >>> DiffPool(8, 5)(torch.randn(2, 8, 50)).shape
        torch.Size([2, 8, 5])
    """

    def __init__(self, channels: int, clusters: int) -> None:
        super().__init__()
        self.assign = _NormReluConv(channels, clusters)

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        scores = self.assign(x, mask, bias=False)  # a per-cluster constant cancels in the softmax over N
        if mask is not None:
            scores = scores.masked_fill(~mask[:, None, :], float("-inf"))
        return x @ torch.softmax(scores, dim=-1).transpose(1, 2)


class DiffUnpool(nn.Module):
    r"""Differentiable unpooling of :math:`K` clusters back to :math:`N` correspondences.

    :math:`S = \mathrm{softmax}_K(\mathrm{Conv}(\mathrm{ReLU}(\mathrm{BN}(\mathrm{CN}(x_{full})))))` from the
    full-resolution features, output :math:`x_{pooled} S`.

    Shape:
        - x_full: :math:`(B, C, N)`, x_pooled: :math:`(B, C, K)`, mask :math:`(B, N)`
        - Output: :math:`(B, C, N)`

    Example:
        >>> DiffUnpool(8, 5)(torch.randn(2, 8, 50), torch.randn(2, 8, 5)).shape
        torch.Size([2, 8, 50])
    """

    def __init__(self, channels: int, clusters: int) -> None:
        super().__init__()
        self.assign = _NormReluConv(channels, clusters)

    def forward(
        self, x_full: torch.Tensor, x_pooled: torch.Tensor, mask: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        assignment = torch.softmax(self.assign(x_full, mask), dim=1)
        return x_pooled @ assignment


class OAFilter(nn.Module):
    r"""OANet's order-aware filter on :math:`K` clusters (its level-2 layer).

    CN-BN-ReLU-Conv over channels; then, with clusters as channels, a BN-ReLU-Conv(K->K) "spatial correlation"
    added to it; then CN-BN-ReLU-Conv over channels again; plus the input.

    Shape:
        - Input: :math:`(B, C, K)`
        - Output: :math:`(B, C, K)`

    Example:
        >>> OAFilter(8, 5)(torch.randn(2, 8, 5)).shape
        torch.Size([2, 8, 5])
    """

    def __init__(self, channels: int, clusters: int) -> None:
        super().__init__()
        self.channel_mix1 = _NormReluConv(channels, channels)
        self.cluster_mix = _NormReluConv(clusters, clusters, context=False)
        self.channel_mix2 = _NormReluConv(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.channel_mix1(x).transpose(1, 2)
        out = out + self.cluster_mix(out)
        return self.channel_mix2(out.transpose(1, 2)) + x


def soft_threshold(
    x: torch.Tensor, tau: torch.Tensor, form: SoftThresholdForm = "linear", scale: Optional[torch.Tensor] = None
) -> torch.Tensor:
    r"""Shrink features towards zero by a threshold: the one soft threshold of the project.

    With :math:`r = \max(|x| - \tau, 0)`:

    - ``"linear"`` (DRSN, Donoho's soft threshold): :math:`\mathrm{sign}(x)\, r`.
    - ``"quadratic"`` (this project's definition of the form the FN-Net paper prefers but never writes down):
      :math:`\mathrm{sign}(x)\, r^2 / s`, with :math:`s` = ``scale`` (the shrinkage passes the channel's mean
      :math:`|x|`, so the function stays homogeneous of degree 1 and stacked blocks cannot blow features up).
      It is zero on :math:`[-\tau, \tau]` like the linear form, continuous with a continuous derivative at
      :math:`|x| = \tau`, damps features less than :math:`s` above the threshold and amplifies those further
      above it ("enhances the expression of inlier components").

    Both are differentiable almost everywhere, ``"quadratic"`` everywhere.

    Args:
        x: features.
        tau: non-negative thresholds, broadcastable to ``x``.
        form: ``"linear"`` or ``"quadratic"``.
        scale: positive scale of the quadratic form, broadcastable to ``x``; ``None`` means 1. Unused by
            ``"linear"``.

    Shape:
        - x: :math:`(*)`, tau and scale: broadcastable to :math:`(*)`
        - Output: :math:`(*)`

    Example:
        >>> soft_threshold(torch.tensor([-3.0, -0.5, 0.5, 3.0]), torch.tensor(1.0))
        tensor([-2., -0.,  0.,  2.])
        >>> soft_threshold(torch.tensor([-3.0, 0.5, 3.0]), torch.tensor(1.0), "quadratic", torch.tensor(2.0))
        tensor([-2.,  0.,  2.])
    """
    r = F.relu(x.abs() - tau)
    if form == "linear":
        return torch.sign(x) * r
    if form == "quadratic":
        squared = r.square()
        return torch.sign(x) * (squared if scale is None else squared / scale)
    raise ValueError(f"soft_threshold: form must be 'linear' or 'quadratic', got {form!r}.")


class Shrinkage(nn.Module):
    r"""DRSN's adaptive soft thresholding with one learned threshold per channel and pair.

    :math:`f_c = \mathrm{GAP}(|f|)`, :math:`\alpha = \sigma(\mathrm{FC}(\mathrm{ReLU}(\mathrm{BN}(\mathrm{FC}(f_c)))))`,
    :math:`\tau = \alpha f_c` (so :math:`0 < \tau < \overline{|f|}`), output :func:`soft_threshold`
    :math:`(f, \tau)` (the quadratic form with scale :math:`f_c`). In training with a batch of one pair, the BN uses its running statistics, since one
    value per channel has no batch variance.

    Args:
        channels: :math:`C`.
        hidden: width of the hidden FC layer; ``None`` means :math:`C` (DRSN's Keras code).
        form: the soft-threshold form, see :func:`soft_threshold`.

    Shape:
        - Input: :math:`(B, C, K)`
        - Output: :math:`(B, C, K)`

    Example:
        >>> Shrinkage(8)(torch.randn(2, 8, 5)).shape
        torch.Size([2, 8, 5])
    """

    def __init__(self, channels: int, hidden: Optional[int] = None, form: SoftThresholdForm = "linear") -> None:
        super().__init__()
        if form not in ("linear", "quadratic"):
            raise ValueError(f"Shrinkage: form must be 'linear' or 'quadratic', got {form!r}.")
        hidden = channels if hidden is None else hidden
        self.form: SoftThresholdForm = form
        self.fc1 = nn.Linear(channels, hidden)
        self.bn = nn.BatchNorm1d(hidden)
        self.fc2 = nn.Linear(hidden, channels)

    def _mean_abs_and_threshold(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # The per-channel MLP runs in the parameters' dtype (under autocast, in its own); its inputs and outputs
        # are (B, C), so these casts cost nothing beside the (B, C, K) features, which stay in x's dtype.
        mean_abs = x.abs().mean(dim=-1).to(self.fc1.weight.dtype)
        h = self.fc1(mean_abs)
        use_batch_stats = self.training and h.shape[0] > 1
        h = F.batch_norm(
            h, self.bn.running_mean, self.bn.running_var, self.bn.weight, self.bn.bias,
            training=use_batch_stats, momentum=self.bn.momentum or 0.1, eps=self.bn.eps,
        )
        alpha = torch.sigmoid(self.fc2(F.relu(h)))
        return mean_abs[..., None].to(x.dtype), (alpha * mean_abs)[..., None].to(x.dtype)

    def threshold(self, x: torch.Tensor) -> torch.Tensor:
        """The per-channel thresholds :math:`\tau` ``(B, C, 1)`` of ``x``."""
        return self._mean_abs_and_threshold(x)[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean_abs, tau = self._mean_abs_and_threshold(x)
        scale = mean_abs.clamp_min(torch.finfo(x.dtype).tiny)
        return soft_threshold(x, tau, self.form, scale)


class FilteringNoiseBlock(nn.Module):
    r"""FN-Net's filtering noise block: PointCN, shrinkage, PointCN, on the :math:`K` clusters.

    Replaces an OANet level-2 layer (:class:`OAFilter`).

    Args:
        channels: :math:`C`.
        hidden: hidden FC width of the shrinkage (``None``: :math:`C`).
        form: soft-threshold form of the shrinkage.

    Shape:
        - Input: :math:`(B, C, K)`
        - Output: :math:`(B, C, K)`

    Example:
        >>> FilteringNoiseBlock(8)(torch.randn(2, 8, 5)).shape
        torch.Size([2, 8, 5])
    """

    def __init__(self, channels: int, hidden: Optional[int] = None, form: SoftThresholdForm = "linear") -> None:
        super().__init__()
        self.context1 = PointCN(channels)
        self.shrinkage = Shrinkage(channels, hidden, form)
        self.context2 = PointCN(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.context2(self.shrinkage(self.context1(x)))
