"""FN-Net: OANet's two-stage order-aware network with filtering noise blocks at level 2.

One stage (:class:`OrderAwareStage`)::

    (B, C_in, N) --conv--> (B, C, N) --PointCN x d/2--> f1 (B, C, N)
        --DiffPool--> (B, C, K) --level 2 (FN blocks or OAFilters)--> (B, C, K)
        --DiffUnpool(f1)--> (B, C, N) --concat f1--> (B, 2C, N)
        --PointCN(2C->C), PointCN x (d/2 - 1)--> (B, C, N) --conv--> logits (B, N)

:class:`FNNet` chains stages: stage 1 sees the coordinates and side channels, every later stage also the
previous stage's epipolar residual and weights (both detached, as in OANet, unless
``FNNet.detach_previous_stage`` is False). Each stage's weights
``relu(tanh(logits))`` give an essential matrix by the weighted eight-point. ``level2="oa"`` turns the same
class into OANet, for ablations.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal, Optional

import torch
import torch.nn.functional as F
from torch import nn

from .errors import InputError, InputTypeError
from .geometry import symmetric_epipolar_distance, weighted_eight_point
from .layers import DiffPool, DiffUnpool, FilteringNoiseBlock, OAFilter, PointCN, PointwiseConv, SoftThresholdForm

__all__ = ["FNNet", "FNNetConfig", "OrderAwareStage", "logits_to_weights", "previous_stage_channels", "stage_essential"]

Level2 = Literal["fn", "oa"]

#: Channels a later stage gets from the one before it: the epipolar residual and the weights.
PREVIOUS_STAGE_CHANNELS = 2


@dataclasses.dataclass(frozen=True, eq=False)
class FNNetConfig(Mapping[str, Any]):
    r"""The settings of an :class:`FNNet` and their defaults, written once.

    Defaults are FN-Net's published shape: 2 stages of depth 6, 128 channels, 500 clusters, with OANet's three
    level-2 layers replaced by three filtering noise blocks (the paper does not say how many), and the linear soft
    threshold (the quadratic form the paper prefers trained worse in this project's ablation, docs/results.md).
    It is a read-only mapping of its fields too (``dict(config)``, ``config["channels"]``, equal to a dict of the
    same settings): checkpoints store that dict and ``FNNet(**it)`` rebuilds the network.

    Args:
        side_channels: extra per-correspondence inputs after the 4 coordinates (e.g. 2 for the Lowe ratio
            and the mutual-nearest flag).
        channels: feature width :math:`C`.
        clusters: clusters :math:`K` of the differentiable pooling.
        depth: level-1 PointCN blocks per stage (half before pooling, half after, as OANet's depth 6).
        stages: number of stages (OANet++ uses 2).
        level2: ``"fn"`` (filtering noise blocks) or ``"oa"`` (OANet's OAFilters).
        level2_blocks: level-2 layers per stage.
        soft_threshold: ``"linear"`` or ``"quadratic"``, see :func:`kornia_fn.layers.soft_threshold`.
        shrinkage_hidden: hidden FC width of the shrinkage (``None``: ``channels``).

    Example:
        >>> config = FNNetConfig(channels=16, clusters=4, level2_blocks=1)
        >>> config.depth, config["channels"], FNNet(**config).config == config
        (6, 16, True)
    """

    side_channels: int = 0
    channels: int = 128
    clusters: int = 500
    depth: int = 6
    stages: int = 2
    level2: Level2 = "fn"
    level2_blocks: int = 3
    soft_threshold: SoftThresholdForm = "linear"
    shrinkage_hidden: Optional[int] = None

    def __post_init__(self) -> None:
        if self.stages < 1:
            raise InputError(f"FNNetConfig: stages must be >= 1, got {self.stages}.")
        if self.depth < 2 or self.depth % 2:
            raise InputError(f"FNNetConfig: depth must be an even number >= 2, got {self.depth}.")
        if self.level2 not in ("fn", "oa"):
            raise InputError(f"FNNetConfig: level2 must be 'fn' or 'oa', got {self.level2!r}.")

    @classmethod
    def of(cls, config: Optional[FNNetConfig] = None, **kwargs: Any) -> FNNetConfig:
        """``config`` (default: the defaults) with the settings ``kwargs`` names replaced."""
        if config is not None and not isinstance(config, cls):
            raise InputTypeError(f"FNNet: config must be an FNNetConfig (settings go by name), got {config!r}.")
        unknown = sorted(set(kwargs) - set(cls._names()))
        if unknown:
            raise InputTypeError(f"FNNet: unknown setting(s) {unknown}; the settings are {list(cls._names())}.")
        return dataclasses.replace(cls() if config is None else config, **kwargs)

    def __getitem__(self, name: str) -> Any:
        if name not in self._names():
            raise KeyError(name)
        return getattr(self, name)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(field.name for field in dataclasses.fields(cls))


def _settings_in_signature(init: Callable[..., None]) -> Callable[..., None]:
    """``init`` with its ``**kwargs`` spelled out as :class:`FNNetConfig`'s fields in its signature, so that what reads
    signatures (``inspect.signature``, LightningCLI's ``init_args``) sees every setting and its default."""
    hints = typing.get_type_hints(FNNetConfig)
    parameters = [p for p in inspect.signature(init).parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    parameters += [inspect.Parameter(field.name, inspect.Parameter.KEYWORD_ONLY, default=field.default,
                                     annotation=hints[field.name]) for field in dataclasses.fields(FNNetConfig)]
    init.__signature__ = inspect.Signature(parameters)  # type: ignore[attr-defined]
    return init


def logits_to_weights(logits: torch.Tensor) -> torch.Tensor:
    """OANet's eight-point weights in [0, 1): ``relu(tanh(logits))``."""
    return F.relu(torch.tanh(logits))


class OrderAwareStage(nn.Module):
    r"""One order-aware stage: level 1 on correspondences, level 2 on clusters, back to logits.

    A building block of :class:`FNNet`; its settings are the stage fields of :class:`FNNetConfig` (``channels``,
    ``clusters``, ``depth``, ``level2``, ``level2_blocks``, ``soft_threshold``, ``shrinkage_hidden``).

    Args:
        in_channels: channels of the per-correspondence input.
        config: the network's shape (default: :class:`FNNetConfig`'s defaults).
        **kwargs: settings of :class:`FNNetConfig` that replace those of ``config``.

    Shape:
        - Input: :math:`(B, C_{in}, N)`, mask :math:`(B, N)`
        - Output: logits :math:`(B, N)`

    Example:
        >>> stage = OrderAwareStage(4, channels=16, clusters=4, level2_blocks=1)
        >>> stage(torch.randn(2, 4, 30)).shape
        torch.Size([2, 30])
    """

    @_settings_in_signature
    def __init__(self, in_channels: int, config: Optional[FNNetConfig] = None, **kwargs: Any) -> None:
        super().__init__()
        config = FNNetConfig.of(config, **kwargs)
        channels, clusters, half = config.channels, config.clusters, config.depth // 2
        self.embed = PointwiseConv(in_channels, channels)
        self.level1_down = nn.ModuleList(PointCN(channels) for _ in range(half))
        self.pool = DiffPool(channels, clusters)
        if config.level2 == "fn":
            level2_layers = [FilteringNoiseBlock(channels, config.shrinkage_hidden, config.soft_threshold)
                             for _ in range(config.level2_blocks)]
        else:
            level2_layers = [OAFilter(channels, clusters) for _ in range(config.level2_blocks)]
        self.level2 = nn.Sequential(*level2_layers)
        self.unpool = DiffUnpool(channels, clusters)
        self.level1_up = nn.ModuleList([PointCN(2 * channels, channels)] + [PointCN(channels) for _ in range(half - 1)])
        self.head = PointwiseConv(channels, 1)

    def forward(self, x: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        # Under autocast the embedding and the first PointCN keep the input's dtype: in bfloat16's 3 significant
        # digits the coordinates lose their sub-pixel epipolar consistency (1.4 % of the shipped weights' inliers
        # flipped on synthetic test pairs, 0.2 % with this; docs/performance.md).
        with torch.autocast(x.device.type, enabled=False):
            x = self.level1_down[0](self.embed(x), mask)
        for block in self.level1_down[1:]:
            x = block(x, mask)
        clusters = self.level2(self.pool(x, mask))
        x = torch.cat([x, self.unpool(x, clusters, mask)], dim=1)
        for block in self.level1_up:
            x = block(x, mask)
        return self.head(x)[:, 0]


class FNNet(nn.Module):
    r"""FN-Net (default) or OANet (``level2="oa"``): inlier logits and essential matrices per stage.

    Its shape and defaults (FN-Net's published shape) are :class:`FNNetConfig`'s; ``FNNet(config)``,
    ``FNNet(**settings)`` and ``FNNet(config, **settings)`` (the settings replace the config's) all build one.

    Args:
        config: the network's shape (default: :class:`FNNetConfig`'s defaults).
        **kwargs: settings of :class:`FNNetConfig` by name (``side_channels``, ``channels``, ``clusters``,
            ``depth``, ``stages``, ``level2``, ``level2_blocks``, ``soft_threshold``, ``shrinkage_hidden``).

    Returns:
        A dict of lists, one entry per stage: ``logits`` :math:`(B, N)`, ``weights`` :math:`(B, N)` in [0, 1)
        and ``E`` :math:`(B, 3, 3)` (unit Frobenius norm, :math:`x_1^\top E x_0 = 0`). Padded entries
        (``mask`` False) have logit 0 and weight 0. The network runs in the dtype of ``xs``, or autocast's
        (except each stage's embedding and first PointCN, which stay in ``xs``'s: the coordinates need more
        digits than bfloat16 holds): logits and weights come out in it, ``E`` in at least float32 (the
        eight-point runs in float64).

    Attributes:
        detach_previous_stage: ``True`` (default, OANet's training): a later stage's residual and weights inputs
            are detached, so the gradient of a loss reaches the inputs ``xs`` (and stage 1) only through each
            stage's own eight-point and coordinates, not the derivative of the loss. ``False`` keeps that path:
            the gradient of the last stage's outputs with respect to ``xs`` is then the full derivative, what a
            matcher trained through the network needs (:class:`~kornia_fn.pipeline.MatchAndFilter` sets it for
            its own forward pass only, with :meth:`previous_stage_gradient`). Not part of the configuration or the
            weights.
        config: the :class:`FNNetConfig` the network was built with (a mapping: ``dict(net.config)``).

    Shape:
        - xs: :math:`(B, N, 4)` normalized ``[x0, y0, x1, y1]``, :math:`N \ge 8`
        - side: :math:`(B, N, S)`
        - mask: :math:`(B, N)` bool

    Example:
        >>> net = FNNet(channels=16, clusters=4, level2_blocks=1)
        >>> out = net(torch.rand(2, 50, 4))
        >>> out["logits"][-1].shape, out["E"][-1].shape
        (torch.Size([2, 50]), torch.Size([2, 3, 3]))
    """

    @_settings_in_signature
    def __init__(self, config: Optional[FNNetConfig] = None, **kwargs: Any) -> None:
        super().__init__()
        self.config = FNNetConfig.of(config, **kwargs)
        first = 4 + self.config.side_channels
        self.stages = nn.ModuleList(
            [OrderAwareStage(first, self.config)]
            + [OrderAwareStage(first + PREVIOUS_STAGE_CHANNELS, self.config) for _ in range(self.config.stages - 1)]
        )
        self.detach_previous_stage = True

    @contextlib.contextmanager
    def previous_stage_gradient(self) -> Iterator[None]:
        """Within the block, later stages keep the gradient of the earlier stages' residual and weights inputs
        (``detach_previous_stage = False``); the setting before it comes back afterwards, also on an error."""
        saved, self.detach_previous_stage = self.detach_previous_stage, False
        try:
            yield
        finally:
            self.detach_previous_stage = saved

    @property
    def side_channels(self) -> int:
        return self.config.side_channels

    def features(self, xs: torch.Tensor, side: Optional[torch.Tensor] = None) -> torch.Tensor:
        """The first stage's input ``(B, 4 + S, N)``: coordinates and side channels, in ``xs``'s dtype."""
        features = xs if side is None else torch.cat([xs, side.to(xs.dtype)], dim=-1)
        if features.shape[-1] != 4 + self.side_channels:
            raise InputError(
                f"FNNet: expected 4 coordinates + {self.side_channels} side channels per correspondence, "
                f"got {features.shape[-1]} values."
            )
        return features.transpose(1, 2)

    def forward(
        self,
        xs: torch.Tensor,
        side: Optional[torch.Tensor] = None,
        mask: Optional[torch.Tensor] = None,
        stages: Optional[int] = None,
        earlier: Optional[Mapping[str, Sequence[torch.Tensor]]] = None,
    ) -> dict[str, list[torch.Tensor]]:
        r"""The stages' outputs; with ``stages`` only the first ``stages`` of them, and with ``earlier`` (the outputs
        of a call with ``stages`` on the same inputs, or on the same rows of them) only the stages after those.

        Example:
            >>> net = FNNet(channels=16, clusters=4, level2_blocks=1).eval()
            >>> xs = torch.rand(3, 50, 4)
            >>> first = net(xs, stages=1)
            >>> rest = net(xs[1:], earlier={key: [value[0][1:]] for key, value in first.items()})
            >>> whole = net(xs)["logits"][-1]
            >>> len(first["logits"]), len(rest["logits"]), torch.allclose(rest["logits"][-1], whole[1:], atol=1e-5)
            (1, 2, True)
        """
        if stages is not None and (isinstance(stages, bool) or not isinstance(stages, int)):
            raise InputError(f"FNNet: stages must be an integer (how many stages to run) or None, got {stages!r}")
        inputs = self.features(xs, side)
        outputs: dict[str, list[torch.Tensor]] = {"logits": [], "weights": [], "E": []}
        if earlier is not None:
            outputs = _checked_earlier(earlier, xs)
        last = len(self.stages) if stages is None else stages
        if not len(outputs["logits"]) < last <= len(self.stages):
            raise InputError(f"FNNet: stages={stages} with {len(outputs['logits'])} earlier stage(s) given: the "
                             f"network has {len(self.stages)} stages; ask for more than the earlier ones, at most all")
        for index in range(len(outputs["logits"]), last):
            previous = None
            if index > 0:
                previous = previous_stage_channels(xs, outputs["E"][-1], outputs["weights"][-1], inputs.dtype,
                                                   detach=self.detach_previous_stage)
            logits, weights = self.run_stage(index, inputs, previous, mask)
            outputs["logits"].append(logits)
            outputs["weights"].append(weights)
            outputs["E"].append(stage_essential(xs, weights, mask))
        return outputs

    def run_stage(
        self,
        index: int,
        inputs: torch.Tensor,
        previous: Optional[torch.Tensor] = None,
        mask: Optional[torch.Tensor] = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and weights ``(B, N)`` of stage ``index`` from :meth:`features` and, after the first stage,
        :func:`previous_stage_channels`."""
        stage_input = inputs if previous is None else torch.cat([inputs, previous], dim=1)
        logits = self.stages[index](stage_input, mask)
        if mask is not None:
            logits = torch.where(mask, logits, torch.zeros_like(logits))
        return logits, logits_to_weights(logits)


def _checked_earlier(earlier: Any, xs: torch.Tensor) -> dict[str, list[torch.Tensor]]:
    """:meth:`FNNet.forward`'s ``earlier``: lists of one length of each stage's logits, weights ``(B, N)`` and E
    ``(B, 3, 3)`` of these ``xs``; else an :class:`InputError` naming what is wrong."""
    keys = ("logits", "weights", "E")
    usage = ("FNNet: earlier must be the outputs of a call with stages= on the same xs, a dict with lists 'logits', "
             "'weights' and 'E' of one length")
    if not isinstance(earlier, Mapping) or any(key not in earlier for key in keys):
        raise InputError(usage)
    lists = all(isinstance(earlier[key], (list, tuple)) for key in keys)
    if not lists or len({len(earlier[key]) for key in keys}) != 1:
        raise InputError(f"{usage}; got {', '.join(f'{key}: {type(earlier[key]).__name__}' for key in keys)}")
    batch, n = xs.shape[:2]
    shapes = {"logits": (batch, n), "weights": (batch, n), "E": (batch, 3, 3)}
    for key in keys:
        for stage, value in enumerate(earlier[key]):
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != shapes[key]:
                got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
                raise InputError(f"{usage}; earlier['{key}'][{stage}] is {got}, these xs need {shapes[key]}")
    return {key: list(earlier[key]) for key in keys}


def _geometry_dtype(dtype: torch.dtype) -> torch.dtype:
    """Eight-point and residuals run in at least float32: float16 cannot hold the squared residuals of outliers."""
    return torch.promote_types(dtype, torch.float32)


def stage_essential(xs: torch.Tensor, weights: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
    r"""A stage's essential matrices from its weights, outside autocast and in at least float32.

    Shape:
        - xs: :math:`(B, N, 4)`, weights and mask: :math:`(B, N)`
        - Output: :math:`(B, 3, 3)`

    Example:
        >>> xs = torch.rand(1, 16, 4)
        >>> stage_essential(xs.bfloat16(), torch.ones(1, 16)).dtype
        torch.float32
    """
    dtype = _geometry_dtype(xs.dtype)
    with torch.autocast(xs.device.type, enabled=False):
        return weighted_eight_point(xs[..., :2].to(dtype), xs[..., 2:].to(dtype), weights.to(dtype), mask)


def previous_stage_channels(
    xs: torch.Tensor,
    E: torch.Tensor,
    weights: torch.Tensor,
    dtype: Optional[torch.dtype] = None,
    detach: bool = True,
) -> torch.Tensor:
    r"""What a later stage adds to its input: the previous stage's residual and weights, ``(B, 2, N)``.

    Detached by default (OANet); ``detach=False`` keeps their gradient (see ``FNNet.detach_previous_stage``). The
    residual is computed outside autocast in at least float32 and clamped to the range of ``dtype`` (the
    features' dtype, by default ``xs``'s), so that outliers' residuals stay finite in float16.

    Shape:
        - xs: :math:`(B, N, 4)`, E: :math:`(B, 3, 3)`, weights: :math:`(B, N)`
        - Output: :math:`(B, 2, N)`

    Example:
        >>> xs = torch.rand(1, 16, 4)
        >>> previous_stage_channels(xs, stage_essential(xs, torch.ones(1, 16)), torch.ones(1, 16)).shape
        torch.Size([1, 2, 16])
    """
    dtype = xs.dtype if dtype is None else dtype
    geometry = _geometry_dtype(xs.dtype)
    with torch.autocast(xs.device.type, enabled=False):
        residual = symmetric_epipolar_distance(xs[..., :2].to(geometry), xs[..., 2:].to(geometry), E.to(geometry))
    if detach:
        residual, weights = residual.detach(), weights.detach()
    residual = residual.clamp(max=torch.finfo(dtype).max).to(dtype)
    return torch.stack([residual, weights.to(dtype)], dim=1)
