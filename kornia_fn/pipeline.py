"""End-to-end fine-tuning: a learned matcher upstream of FNFilter, trained through its weighted eight-point.

:class:`MatchAndFilter` is a complete, differentiable two-view pipeline:

1. keypoints from a fixed detector (any :class:`kornia.feature` detector; SIFT by default, computed once),
2. :class:`DescriptorHead`, a small CNN whose dense descriptors are sampled at the keypoints, or
   :class:`ALIKEDDescriptorHead`, the descriptor part of Kornia's pretrained ALIKED (its backbone frozen),
3. :class:`SoftMatcher`: for every keypoint of image 0 (or only its hard mutual nearest neighbours,
   ``mutual_only``), a softmax over the descriptor similarities of image 1 gives the *expected* matching position,
   differentiable in the descriptors, plus the Lowe ratio and the mutual-nearest flag of the hard match (FN-Net's
   side inputs, not differentiated),
4. :class:`~kornia_fn.FNFilter`: inlier weights and the weighted eight-point E.

:func:`pipeline_loss` (classification + essential loss of :mod:`kornia_fn.losses`) back-propagates through
the eight-point into the soft positions and from there into the descriptor head. Either part can be frozen:
``freeze_filter`` keeps a pretrained FN-Net fixed and trains only the matcher (gradients still flow *through*
the filter), ``freeze_descriptor`` trains only the filter on the matcher's output.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from .errors import InputError
from .filter import FNFilter
from .geometry import LABEL_THRESHOLD, essential_from_pose, inlier_labels, normalize_keypoints, symmetric_epipolar_distance
from .losses import classification_loss, essential_loss, virtual_correspondences

__all__ = ["ALIKEDDescriptorHead", "DescriptorHead", "MatchAndFilter", "SoftMatcher", "pipeline_loss"]


class DescriptorHead(nn.Module):
    r"""A small CNN of unit-norm dense descriptors, sampled at keypoints.

    Args:
        dim: descriptor length.
        width: channels of the hidden layers.

    Shape:
        - image: :math:`(1, 1, H, W)` grayscale in [0, 1], keypoints :math:`(N, 2)` pixels
        - Output: :math:`(N, D)`

    Example:
        >>> DescriptorHead(dim=16)(torch.rand(1, 1, 64, 64), torch.rand(10, 2) * 63).shape
        torch.Size([10, 16])
    """

    def __init__(self, dim: int = 64, width: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(1, width, 3, padding=1), nn.ReLU(),
            nn.Conv2d(width, width, 3, padding=1, stride=2), nn.ReLU(),
            nn.Conv2d(width, width, 3, padding=1), nn.ReLU(),
            nn.Conv2d(width, dim, 3, padding=1),
        )

    def forward(self, image: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        if image.dim() != 4 or image.shape[:2] != (1, 1):
            raise InputError(f"DescriptorHead: the image must be (1, 1, H, W) gray, got {tuple(image.shape)} (ALIKED's "
                             "cached samples are read by ALIKEDDescriptorHead: descriptor: aliked-n16).")
        dense = self.net(image)
        height, width = image.shape[-2:]
        grid = torch.stack([keypoints[:, 0] / (width - 1), keypoints[:, 1] / (height - 1)], -1) * 2 - 1
        sampled = F.grid_sample(dense, grid[None, None].to(dense.dtype), align_corners=True)[0, :, 0].T
        return F.normalize(sampled, dim=-1)


class ALIKEDDescriptorHead(nn.Module):
    r"""The descriptor of Kornia's pretrained ALIKED at given keypoints, with its last two layers trainable.

    ALIKED's descriptor head (SDDH) samples the backbone's dense features at ``n_pos`` deformable positions around
    each keypoint (offsets from a small convolution of the 3 x 3 patch), maps every sample by a 1 x 1 convolution
    (``sf_conv``, then SELU) and sums them with per-position matrices (``agg_weights``) into the descriptor. Here
    the backbone and the offsets stay as pretrained (no gradient, evaluation mode); ``sf_conv`` and ``agg_weights``
    are trained. The sampled features, :meth:`samples`, therefore do not change during training and can be computed
    once per image: :meth:`forward` takes either an image or those cached samples.

    Args:
        aliked: a :class:`kornia.feature.ALIKED` (e.g. :func:`kornia_fn.matching.load_aliked`); its descriptor head's
            trained layers are copied, the network itself is kept frozen.

    Shape:
        - image: :math:`(1, 1, H, W)` or :math:`(1, 3, H, W)` in [0, 1], keypoints :math:`(N, 2)` pixels, or
          samples :math:`(N, n_{pos}, C)`
        - Output: :math:`(N, D)`, unit norm

    Example:
        >>> import kornia.feature as KF
        >>> head = ALIKEDDescriptorHead(KF.ALIKED("aliked-t16"))   # random weights here
        >>> head(torch.rand(1, 1, 64, 64), torch.rand(10, 2) * 63).shape
        torch.Size([10, 64])
    """

    def __init__(self, aliked: nn.Module) -> None:
        super().__init__()
        if not hasattr(aliked, "desc_head") or not hasattr(aliked, "extract_dense_map"):
            raise InputError(f"ALIKEDDescriptorHead: needs a kornia.feature.ALIKED, got {type(aliked).__name__}.")
        sddh = aliked.desc_head
        if sddh.mask or sddh.conv2d:
            raise InputError("ALIKEDDescriptorHead: only ALIKED's SDDH without mask and conv2d (the pretrained "
                             "models') is supported.")
        self.backbone = aliked.eval()
        for p in self.backbone.parameters():
            p.requires_grad_(False)
        self.sf_conv = nn.Parameter(sddh.sf_conv.weight.detach().flatten(1).clone())  # (C, C)
        self.agg_weights = nn.Parameter(sddh.agg_weights.detach().clone())  # (n_pos, C, D)
        self.n_pos, self.channels = sddh.n_pos, self.sf_conv.shape[0]

    def train(self, mode: bool = True) -> "ALIKEDDescriptorHead":
        super().train(mode)
        self.backbone.eval()  # frozen: its batch-norm statistics stay as pretrained
        return self

    @torch.no_grad()
    def samples(self, image: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        """ALIKED's dense features at the deformable positions of each keypoint (the frozen part), :math:`(N, n_{pos}, C)`.

        The same computation as ALIKED's SDDH up to its ``sf_conv`` (with the pretrained offsets).
        """
        if image.dim() != 4 or image.shape[0] != 1 or image.shape[1] not in (1, 3):
            raise InputError(f"ALIKEDDescriptorHead: the image must be (1, 1, H, W) or (1, 3, H, W), got "
                             f"{tuple(image.shape)}.")
        _check_keypoints(keypoints, "ALIKEDDescriptorHead")
        rgb = image.expand(-1, 3, -1, -1) if image.shape[1] == 1 else image
        dense = self.backbone.extract_dense_map(rgb)[0][0]  # (C, H, W), unit norm per pixel
        sddh = self.backbone.desc_head
        channels, height, width = dense.shape
        wh = keypoints.new_tensor([[width - 1, height - 1]])
        conv_offset, gate, conv_offset_1x1 = sddh.offset_conv
        patch = sddh.get_patches_func(dense, keypoints.long(), sddh.kernel_size)
        offset = gate(F.linear(patch.flatten(1), conv_offset.weight.flatten(1), conv_offset.bias)[:, :, None, None])
        offset = F.linear(offset.flatten(1), conv_offset_1x1.weight.flatten(1), conv_offset_1x1.bias)
        offset = offset.clamp(-max(height, width) / 4.0, max(height, width) / 4.0)
        offset = offset.view(len(keypoints), 2, sddh.n_pos).permute(0, 2, 1)
        position = 2.0 * (keypoints[:, None] + offset) / wh[None] - 1
        sampled = F.grid_sample(dense[None], position.reshape(1, -1, 1, 2).to(dense.dtype), mode="bilinear",
                                align_corners=True)
        return sampled.reshape(channels, len(keypoints), sddh.n_pos).permute(1, 2, 0)

    def describe(self, samples: torch.Tensor) -> torch.Tensor:
        """Descriptors :math:`(N, D)` from :meth:`samples`: the trainable layers."""
        if samples.dim() != 3 or tuple(samples.shape[1:]) != (self.n_pos, self.channels):
            raise InputError(f"ALIKEDDescriptorHead: samples must be (N, {self.n_pos}, {self.channels}) (this ALIKED's "
                             f"positions and channels), got {tuple(samples.shape)}.")
        features = F.selu(F.linear(samples.to(self.sf_conv.dtype), self.sf_conv))
        return F.normalize(features.flatten(1) @ self.agg_weights.flatten(0, 1), dim=1)

    def forward(self, image: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        """Descriptors of ``keypoints`` in ``image``, or of cached :meth:`samples` (a 3-D ``image``)."""
        if image.dim() == 3:
            if len(image) != len(keypoints):
                raise InputError(f"ALIKEDDescriptorHead: {len(image)} cached samples for {len(keypoints)} keypoints.")
            return self.describe(image)
        return self.describe(self.samples(image, keypoints))


def _check_keypoints(keypoints: torch.Tensor, name: str) -> None:
    if keypoints.dim() != 2 or keypoints.shape[1] != 2:
        raise InputError(f"{name}: keypoints must be (N, 2) pixels, got {tuple(keypoints.shape)}.")
    if not bool(torch.isfinite(keypoints).all()):
        raise InputError(f"{name}: keypoints hold NaN or infinite values.")


class SoftMatcher(nn.Module):
    r"""Differentiable nearest-neighbour matching: expected positions under a softmax over similarities.

    Args:
        temperature: softmax temperature on the cosine similarities.
        mutual_only: keep only the keypoints of image 0 whose hard nearest neighbour is mutual
            (:func:`kornia_fn.matching.mutual_nn_matches`, the matches ALIKED's tools give FNFilter); ``False``:
            every keypoint of image 0 (OANet's putative matches).

    Returns:
        ``index0`` :math:`(M,)` (the rows of image 0 kept: all, or the mutual ones), ``keypoints1`` :math:`(M, 2)`
        (the expected partner of each), ``ratio`` and ``mutual`` :math:`(M,)` of the hard nearest neighbour (no
        gradient).

    Shape:
        - desc0 :math:`(N_0, D)`, desc1 :math:`(N_1, D)`, keypoints1 :math:`(N_1, 2)`

    Example:
        >>> d = F.normalize(torch.randn(5, 8), dim=-1)
        >>> out = SoftMatcher(0.01)(d, d, torch.arange(10.).reshape(5, 2))
        >>> torch.allclose(out["keypoints1"], torch.arange(10.).reshape(5, 2), atol=1e-3)
        True
    """

    def __init__(self, temperature: float = 0.05, mutual_only: bool = False) -> None:
        super().__init__()
        if not temperature > 0:
            raise InputError(f"SoftMatcher: temperature must be positive, got {temperature!r}.")
        self.temperature = temperature
        self.mutual_only = mutual_only

    def forward(self, desc0: torch.Tensor, desc1: torch.Tensor, keypoints1: torch.Tensor) -> dict[str, torch.Tensor]:
        similarity = desc0 @ desc1.T
        with torch.no_grad():
            distance = (2 - 2 * similarity).clamp_min(0).sqrt()
            nearest = distance.topk(min(2, distance.shape[1]), dim=1, largest=False)
            ratio = nearest.values[:, 0] / nearest.values[:, -1].clamp_min(1e-8)
            mutual = (distance.argmin(dim=0)[nearest.indices[:, 0]] == torch.arange(len(desc0), device=desc0.device))
            index0 = mutual.nonzero()[:, 0] if self.mutual_only else torch.arange(len(desc0), device=desc0.device)
        assignment = torch.softmax(similarity[index0] / self.temperature, dim=1)
        return {"index0": index0, "keypoints1": assignment @ keypoints1, "ratio": ratio[index0],
                "mutual": mutual[index0].to(desc0.dtype)}


class MatchAndFilter(nn.Module):
    r"""Descriptor head, soft matcher and FNFilter as one module, trainable end to end.

    Args:
        fn_filter: the filter (e.g. ``FNFilter(pretrained="sift", robust=None)``, or ``pretrained="any"``, the
            keypoints-only weights ``FNFilter(pretrained=True)`` runs on ALIKED's matches); it must take
            ``("ratio", "mutual")`` or no side information, and end with the differentiable eight-point
            (``robust=None``: the gradient of the pose loss flows through it). Its network's later stages take
            the earlier stages' residual and weights with their gradient during the pipeline's forward pass
            (:meth:`~kornia_fn.model.FNNet.previous_stage_gradient`; the filter itself is left as it was), so the
            matcher gets the derivative of the loss.
        descriptor: the descriptor head (default :class:`DescriptorHead`; or :class:`ALIKEDDescriptorHead`), a module
            ``descriptor(image, keypoints) -> (N, D)``; what it leaves frozen stays frozen.
        matcher: the soft matcher (default :class:`SoftMatcher`).
        freeze_filter: keep the filter's parameters (and batch statistics) fixed.
        freeze_descriptor: keep the descriptor head fixed.

    Returns:
        FNFilter's dict for the pairs (dict layout: flat over all pairs with ``batch_indexes``), plus the
        differentiable ``keypoints0`` / ``keypoints1`` it was given.

    Example:
        >>> pipeline = MatchAndFilter(FNFilter(channels=16, clusters=4, depth=2, level2_blocks=1))
        >>> K = torch.tensor([[50., 0., 32.], [0., 50., 32.], [0., 0., 1.]])
        >>> out = pipeline([torch.rand(1, 1, 64, 64)], [torch.rand(1, 1, 64, 64)],
        ...                [torch.rand(20, 2) * 63], [torch.rand(20, 2) * 63], K[None], K[None])
        >>> out["weights"].shape, out["E"].shape
        (torch.Size([20]), torch.Size([1, 3, 3]))
    """

    def __init__(
        self,
        fn_filter: FNFilter,
        descriptor: Optional[nn.Module] = None,
        matcher: Optional[nn.Module] = None,
        freeze_filter: bool = False,
        freeze_descriptor: bool = False,
    ) -> None:
        super().__init__()
        unsupported = set(fn_filter.side_info) - {"ratio", "mutual"}
        if unsupported:
            raise InputError(f"MatchAndFilter: the soft matcher provides ratio and mutual, not {sorted(unsupported)}.")
        if fn_filter.robust is not None:
            raise InputError(
                "MatchAndFilter: the filter's robust step is not differentiable; build it with robust=None "
                "(e.g. FNFilter(pretrained='sift', robust=None)) so the pose loss reaches the descriptors."
            )
        self.fn_filter = fn_filter
        self.descriptor = descriptor if descriptor is not None else DescriptorHead()
        self.matcher = matcher if matcher is not None else SoftMatcher()
        self.freeze_filter = freeze_filter
        self.freeze_descriptor = freeze_descriptor
        for part, frozen in ((self.fn_filter, freeze_filter), (self.descriptor, freeze_descriptor)):
            for p in part.parameters():
                if frozen:  # the rest is left as the part has it (ALIKEDDescriptorHead's frozen backbone)
                    p.requires_grad_(False)

    def train(self, mode: bool = True) -> "MatchAndFilter":
        super().train(mode)
        if self.freeze_filter:
            self.fn_filter.eval()
        if self.freeze_descriptor:
            self.descriptor.eval()
        return self

    def forward(
        self,
        images0: list[torch.Tensor],
        images1: list[torch.Tensor],
        keypoints0: list[torch.Tensor],
        keypoints1: list[torch.Tensor],
        K0: torch.Tensor,
        K1: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        kp0_all, kp1_all, ratios, mutuals, pair_ids = [], [], [], [], []
        for pair, (image0, image1, kp0, kp1) in enumerate(zip(images0, images1, keypoints0, keypoints1)):
            matched = self.matcher(self.descriptor(image0, kp0), self.descriptor(image1, kp1), kp1)
            kp0 = kp0[matched["index0"]]
            kp0_all.append(kp0)
            kp1_all.append(matched["keypoints1"])
            ratios.append(matched["ratio"])
            mutuals.append(matched["mutual"])
            pair_ids.append(torch.full((len(kp0),), pair, dtype=torch.long, device=kp0.device))
        matches = {"keypoints0": torch.cat(kp0_all), "keypoints1": torch.cat(kp1_all),
                   "batch_indexes": torch.cat(pair_ids), "ratio": torch.cat(ratios), "mutual": torch.cat(mutuals)}
        # The loss reaches the matcher through every stage of the network: a later stage's residual and weights
        # inputs keep their gradient (OANet detaches them, which leaves a partial derivative, of the wrong sign
        # for some networks, and no gradient at all for stage 1 of a filter trained here).
        with self.fn_filter.model.previous_stage_gradient():
            out = self.fn_filter({**matches, "K0": K0, "K1": K1})
        out.update(matches)
        return out


def pipeline_loss(
    out: dict[str, torch.Tensor],
    K0: torch.Tensor,
    K1: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    essential_weight: float = 1.0,
    classification_weight: float = 0.1,
    label_threshold: float = LABEL_THRESHOLD,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    r"""Essential loss on virtual correspondences plus the balanced classification loss, for :class:`MatchAndFilter`.

    Labels come from the ground-truth residual of the (soft) correspondences, detached. Pairs that FNFilter
    marked invalid (fewer than 8 matches) are left out.

    Shape:
        - K0, K1, R: :math:`(B, 3, 3)`, t: :math:`(B, 3, 1)`
    """
    valid = out["valid"]
    essential = out["E"].new_zeros(())
    if bool(valid.any()):
        x0, x1 = virtual_correspondences(R[valid].double(), t[valid].double())
        essential = essential_loss(out["E"][valid], x0.to(out["E"].dtype), x1.to(out["E"].dtype))
    batch_indexes = out["batch_indexes"]
    E_true = essential_from_pose(R, t)
    x0 = normalize_keypoints(out["keypoints0"][:, None], K0[batch_indexes])[:, 0]
    x1 = normalize_keypoints(out["keypoints1"][:, None], K1[batch_indexes])[:, 0]
    residual = symmetric_epipolar_distance(x0[:, None], x1[:, None], E_true[batch_indexes])[:, 0].detach()
    labels = inlier_labels(residual, label_threshold)
    per_pair = [classification_loss(out["logits"][batch_indexes == b][None], labels[batch_indexes == b][None])
                for b in valid.nonzero()[:, 0].tolist()]
    classification = torch.stack(per_pair).mean() if per_pair else out["logits"].new_zeros(())
    total = essential_weight * essential + classification_weight * classification
    return total, {"essential": essential.detach(), "classification": classification.detach(),
                   "inlier_share": labels.float().mean()}
