"""MAP network and loss configuration (frozen dataclasses; no torch here)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

FUSIONS = ("adaptive", "no_pom", "no_ep", "univ2x", "ego_mlp", "occ")


# (ego box enlargement in m, added to its length and to its width; weight) per collision term
# (``losses.collision_loss``): UniV2X keeps UniAD's three CollisionLoss terms (deltas 0, 0.5 and
# 1.0 m; weights 2.5, 1.0 and 0.25).
COLLISION_TERMS = {"single": ((0.0, 1.0),), "univ2x": ((0.0, 2.5), (0.5, 1.0), (1.0, 0.25))}
# How a map class's mask target is made at the mask resolution (``losses.map_targets``):
# "area", the fraction of the cell the class covers, for every class; "lines", the same for
# drivable and crosswalk, but a divider or boundary cell is 1 wherever the line crosses it
# (a line one or two pixels wide covers at most half a 2 m cell, so its area target never
# exceeds the 0.5 at which the IoU counts a cell: the line classes' IoU is ~0 by construction).
MASK_TARGETS = ("area", "lines")
# The planning decoder's outputs per future step: "gaussian", UniV2X's bivariate Gaussian (μ, σ,
# ρ; σ and ρ meaningful only under the NLL term); "mean", μ alone.
PLAN_HEADS = ("gaussian", "mean")
# The training objectives a run can choose (map-sim train --collision-loss): LossWeights fields set.
COLLISION_LOSSES = {"single": {}, "univ2x": {"collision": 1.0, "collision_terms": "univ2x"}}


@dataclass(frozen=True)
class LossWeights:
    """Weights of the training objective (``losses.py``).

    map: Dice + focal mapping loss (every decoder layer); ade: masked ADE of the fused
    trajectory; collision: differentiable box-overlap area; adaptive_l2 / adaptive_col /
    adaptive_off: the paper's α, β, γ of the adaptive loss; gaussian_nll: the negative
    log-likelihood of each step's displacement under the decoder's bivariate Gaussian (σ, ρ),
    0 leaving σ and ρ unsupervised as UniV2X does. ``collision_terms``: "single", the
    overlap of the ego box as it is; "univ2x", UniV2X's (UniAD's) three terms, the ego box
    enlarged by 0, 0.5 and 1.0 m, weighted 2.5, 1.0 and 0.25 (``COLLISION_TERMS``).
    occupancy: weight of the occupancy branch's Dice + BCE against the other agents' future
    boxes (only a head with the branch, ``fusion="occ"``, has the term). ``mask_targets``: a
    ``MASK_TARGETS`` key, how the map masks are supervised and scored.
    """

    map: float = 1.0
    dice: float = 1.0
    focal: float = 1.0
    ade: float = 1.0
    collision: float = 0.1
    adaptive_l2: float = 0.1
    adaptive_col: float = 1.0
    adaptive_off: float = 1.0
    collision_terms: str = "single"
    gaussian_nll: float = 0.0
    occupancy: float = 1.0
    mask_targets: str = "area"

    def __post_init__(self) -> None:
        if self.collision_terms not in COLLISION_TERMS:
            raise ValueError(f"collision_terms must be one of {', '.join(COLLISION_TERMS)}, got {self.collision_terms!r}")
        if self.mask_targets not in MASK_TARGETS:
            raise ValueError(f"mask_targets must be one of {', '.join(MASK_TARGETS)}, got {self.mask_targets!r}")


@dataclass(frozen=True)
class MapConfig:
    """Architecture. ``stride``: BEV encoder output stride (tokens = (bev_size/stride)²);
    ``mask_stride``: resolution of predicted masks; ``fusion`` selects MAP ("adaptive"), its
    ablations (no_pom: α ≡ 1, no_ep: α ≡ 0), the UniV2X-style head, or an ego-status-only MLP
    in the manner of AD-MLP ("ego_mlp": no BEV, no map, no α), or the collision-aware MAP
    ("occ": MAP's adaptive fusion, then the planning query over an occupancy memory from a
    light agent branch that predicts the other agents' future occupancy); ``folded_attention``
    computes cross-attention from its few queries without projecting the BEV memory (the same
    function up to float rounding, see ``model.few_query_attention``); ``inference_batch``: the
    most frames ``MapNet.plan`` runs in one forward pass (larger batches go in chunks);
    ``dropped_channels``: comma-separated indices of BEV channels the network zeroes before it
    sees them (a run without the road channels, whose map can then only come through POM);
    ``cooperative``: the V2X payload whose received messages are fused into the input BEV
    (``map_sim.v2x.fusion.fused_bev``; "none": the ego's BEV alone); ``plan_head``: a
    ``PLAN_HEADS`` key, what the decoder predicts per step ("mean" needs no Gaussian NLL)."""

    name: str = "small"
    bev_channels: int = 5
    bev_size: int = 200
    stride: int = 8
    mask_stride: int = 4
    dim: int = 64
    heads: int = 4
    map_layers: int = 2
    ep_layers: int = 1
    map_classes: int = 4
    future_steps: int = 10
    ego_dims: int = 5
    commands: int = 3
    fusion: str = "adaptive"
    folded_attention: bool = False
    inference_batch: int = 256
    dropped_channels: str = ""
    cooperative: str = "none"
    plan_head: str = "gaussian"
    loss: LossWeights = dataclasses.field(default_factory=LossWeights)

    def __post_init__(self) -> None:
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.plan_head not in PLAN_HEADS:
            raise ValueError(f"plan_head must be one of {', '.join(PLAN_HEADS)}, got {self.plan_head!r}")
        if self.plan_head == "mean" and self.loss.gaussian_nll:
            raise ValueError("plan_head 'mean' has no σ and ρ: a Gaussian NLL weight needs plan_head 'gaussian'")
        if self.bev_size % self.stride or self.bev_size % self.mask_stride or self.stride % self.mask_stride:
            raise ValueError(
                f"bev_size ({self.bev_size}) must be divisible by stride ({self.stride}) and mask_stride "
                f"({self.mask_stride}), and stride by mask_stride"
            )
        if self.dim % self.heads or self.dim % 2:
            raise ValueError(f"dim ({self.dim}) must be even and divisible by heads ({self.heads})")
        bad = [c for c in self.dropped_channels.split(",") if c and not (c.isdigit() and int(c) < self.bev_channels)]
        if bad:
            raise ValueError(f"dropped_channels: {bad[0]!r} is not a channel index below {self.bev_channels}")

    @property
    def kept_channels(self) -> tuple[bool, ...]:
        """Per BEV channel, whether the network sees it (``dropped_channels``)."""
        dropped = {int(c) for c in self.dropped_channels.split(",") if c}
        return tuple(c not in dropped for c in range(self.bev_channels))

    @property
    def tokens(self) -> int:
        return (self.bev_size // self.stride) ** 2

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: object) -> MapConfig:
        """The config stored as ``to_dict()``; ValueError naming the field if it is not one."""
        data = dict(_typed_fields(cls, data, "config"))
        data["loss"] = LossWeights(**_typed_fields(LossWeights, data.get("loss", {}), "config.loss"))
        return cls(**data)


def _typed_fields(cls, data: object, where: str) -> dict:
    """``data`` checked against the dataclass ``cls``: known fields only, each of its default's
    type (ints > 0, floats finite), so a hand-made checkpoint fails with the field named."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
    instance = cls()
    defaults = {f.name: getattr(instance, f.name) for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(defaults))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown field")
    for name, value in data.items():
        default = defaults[name]
        if isinstance(default, LossWeights):
            continue  # checked field by field by the caller
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{where}.{name}: expected true or false, got {value!r}")
        elif isinstance(default, int):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{where}.{name}: expected an integer >= 1, got {value!r}")
        elif isinstance(default, float):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{where}.{name}: expected a finite number >= 0, got {value!r}")
        elif isinstance(default, str) and not isinstance(value, str):
            raise ValueError(f"{where}.{name}: expected a string, got {value!r}")
    return data


CONFIGS = {
    # Trainable on 2 CPU cores: 25 × 25 = 625 BEV tokens of 64-d.
    "small": MapConfig(),
    # As UniV2X's planner: 200 × 200 BEV input, 256-d, 8 heads, 3 decoder layers. Its 2,500
    # tokens make projecting the memory the attention's main cost, hence the folded path (the
    # small config keeps the standard one, so its shipped checkpoints replay bit for bit). Its
    # encoder's activations (~5 MB per frame and layer at 100 × 100) stay in cache one frame at a
    # time and not 32 at a time, so inference runs frame by frame (benchmarks/bench_map.py).
    "paper": MapConfig(
        name="paper", stride=4, mask_stride=2, dim=256, heads=8, map_layers=3, ep_layers=3,
        folded_attention=True, inference_batch=1,
    ),
}


def get_config(name: str, fusion: str = "adaptive") -> MapConfig:
    if name not in CONFIGS:
        raise ValueError(f"unknown MAP config {name!r}; valid: {', '.join(CONFIGS)}")
    return dataclasses.replace(CONFIGS[name], fusion=fusion)
