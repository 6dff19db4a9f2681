"""MAP's training objective (paper §3.5).

Only the fused trajectory is supervised for planning; the EP branch gets no loss of its own.
Shapes: B batch, T future steps, K obstacles, Q map classes.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from map_sim.observe.map_mask import MAP_LAYERS
from policies.map.config import COLLISION_TERMS, LossWeights
from policies.map.model import MapOutput

EGO_LENGTH, EGO_WIDTH = 5.0, 2.0


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def box_corners(xy: torch.Tensor, yaw: torch.Tensor, length: torch.Tensor, width: torch.Tensor) -> torch.Tensor:
    """Counter-clockwise corners (..., 4, 2) of oriented boxes (centre xy (..., 2), yaw (...))."""
    sl = torch.tensor([1.0, -1.0, -1.0, 1.0], device=xy.device)
    sw = torch.tensor([1.0, 1.0, -1.0, -1.0], device=xy.device)
    lx = (length / 2).unsqueeze(-1) * sl
    ly = (width / 2).unsqueeze(-1) * sw
    c, s = torch.cos(yaw).unsqueeze(-1), torch.sin(yaw).unsqueeze(-1)
    return torch.stack([c * lx - s * ly, s * lx + c * ly], dim=-1) + xy.unsqueeze(-2)


def _inside(points: torch.Tensor, poly: torch.Tensor) -> torch.Tensor:
    """(..., P) whether each point (..., P, 2) lies in the CCW convex polygon (..., 4, 2)."""
    edges = torch.roll(poly, -1, dims=-2) - poly  # (..., 4, 2)
    rel = points.unsqueeze(-2) - poly.unsqueeze(-3)  # (..., P, 4, 2)
    return (_cross(edges.unsqueeze(-3), rel) >= -1e-9).all(dim=-1)


def convex_intersection_area(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Area (...) of the intersection of two CCW quadrilaterals (..., 4, 2), differentiable in
    their corner coordinates.

    The intersection polygon's vertices are the corners of each box inside the other and the
    edge-edge crossings (at most 24 candidates); they are ordered by angle around their mean
    and the shoelace formula gives the area. Boxes that do not overlap give exactly 0.
    """
    p_in = _inside(p, q)  # (..., 4)
    q_in = _inside(q, p)
    a, b = p.unsqueeze(-2), torch.roll(p, -1, dims=-2).unsqueeze(-2)  # (..., 4, 1, 2)
    c, d = q.unsqueeze(-3), torch.roll(q, -1, dims=-2).unsqueeze(-3)  # (..., 1, 4, 2)
    r, s = b - a, d - c
    denom = _cross(r, s)  # (..., 4, 4)
    safe = torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom))
    t = _cross(c - a, s) / safe
    u = _cross(c - a, r) / safe
    hit = (denom.abs() > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (a + t.unsqueeze(-1) * r).flatten(-3, -2)  # (..., 16, 2)
    pts = torch.cat([p, q, crossings], dim=-2)  # (..., 24, 2)
    valid = torch.cat([p_in, q_in, hit.flatten(-2)], dim=-1)  # (..., 24)
    count = valid.sum(-1)  # (...)
    w = valid.unsqueeze(-1).to(pts.dtype)
    centre = (pts * w).sum(-2) / count.clamp(min=1).unsqueeze(-1)  # (..., 2)
    rel = pts - centre.unsqueeze(-2)
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    angle = torch.where(valid, angle, torch.full_like(angle, 10.0))  # invalid sort last
    order = angle.argsort(dim=-1)
    ordered = torch.gather(pts, -2, order.unsqueeze(-1).expand_as(pts))
    ordered_valid = torch.gather(valid, -1, order)
    # Invalid tail points collapse onto the first vertex: their edges add no area.
    ordered = torch.where(ordered_valid.unsqueeze(-1), ordered, ordered[..., :1, :].expand_as(ordered))
    area = 0.5 * _cross(ordered, torch.roll(ordered, -1, dims=-2)).sum(-1).abs()
    return torch.where(count >= 3, area, torch.zeros_like(area))


def collision_loss(
    traj: torch.Tensor,
    gt_yaw: torch.Tensor,
    valid: torch.Tensor,
    obstacles: torch.Tensor,
    obstacles_valid: torch.Tensor,
    margin_m: float = 0.0,
) -> torch.Tensor:
    """Σ_t m_t Σ_j Ω(B(x̂_t, ŷ_t, θ_gt,t), B_j,t), averaged over the batch; the ego box B is
    enlarged by ``margin_m`` in length and in width.

    traj (B, T, 2) predicted; gt_yaw (B, T); valid (B, T); obstacles (B, T, K, 5) as x, y,
    yaw, length, width; obstacles_valid (B, T, K).
    """
    length, width = torch.full_like(gt_yaw, EGO_LENGTH + margin_m), torch.full_like(gt_yaw, EGO_WIDTH + margin_m)
    ego = box_corners(traj, gt_yaw, length, width)
    other = box_corners(obstacles[..., :2], obstacles[..., 2], obstacles[..., 3], obstacles[..., 4])
    area = convex_intersection_area(ego.unsqueeze(2).expand_as(other), other)  # (B, T, K)
    mask = obstacles_valid & valid.unsqueeze(-1)
    return (area * mask).sum((1, 2)).mean()


def ade_loss(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Masked average displacement error (m) over valid steps, averaged over the batch."""
    return _mean_over_valid_steps(torch.linalg.norm(traj - gt, dim=-1), valid)


def _mean_over_valid_steps(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """values (B, T) averaged over each sample's valid (B, T) steps, then over the batch."""
    m = valid.to(values.dtype)
    return ((values * m).sum(1) / m.sum(1).clamp(min=1)).mean()


def gaussian_nll_loss(
    mu: torch.Tensor, sigma: torch.Tensor, rho: torch.Tensor, target: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """Negative log-likelihood of each step's displacement under the decoder's bivariate
    Gaussian, averaged over the valid steps of each sample, then over the batch.

    mu (B, T, 2) predicted displacements, sigma (B, T, 2) > 0, rho (B, T) in (-1, 1), target
    (B, T, 2) ground-truth displacements (m); valid (B, T): both ends of the step are known.
    """
    d = (target - mu) / sigma
    r = rho.clamp(-0.99, 0.99)
    one = 1 - r**2
    z = (d[..., 0] ** 2 + d[..., 1] ** 2 - 2 * r * d[..., 0] * d[..., 1]) / (2 * one)
    nll = math.log(2 * math.pi) + torch.log(sigma).sum(-1) + 0.5 * torch.log(one) + z
    return _mean_over_valid_steps(nll, valid)


def points_in_boxes(points: torch.Tensor, obstacles: torch.Tensor, obstacles_valid: torch.Tensor) -> torch.Tensor:
    """(B, T): the point (B, T, 2) lies in some valid obstacle box (B, T, K, 5) of its step."""
    boxes = box_corners(obstacles[..., :2], obstacles[..., 2], obstacles[..., 3], obstacles[..., 4])
    inside = _inside(points.unsqueeze(2).unsqueeze(-2), boxes).squeeze(-1)  # (B, T, K)
    return (inside & obstacles_valid).any(-1)


def undrivable(points: torch.Tensor, drivable: torch.Tensor, resolution: float) -> torch.Tensor:
    """(B, T): the ego-frame point (B, T, 2) falls on a non-drivable cell of ``drivable``
    (B, S, S), row 0 ahead and column 0 left; points off the raster count as undrivable."""
    size = drivable.shape[-1]
    half = size * resolution / 2
    row = torch.floor((half - points[..., 0]) / resolution).long()
    col = torch.floor((half - points[..., 1]) / resolution).long()
    inside = (row >= 0) & (row < size) & (col >= 0) & (col < size)
    b = torch.arange(points.shape[0], device=points.device).unsqueeze(1).expand_as(row)
    on_road = drivable[b, row.clamp(0, size - 1), col.clamp(0, size - 1)] > 0
    return ~(inside & on_road)


def adaptive_loss(out: MapOutput, batch: dict, weights: LossWeights, resolution: float) -> dict[str, torch.Tensor]:
    """α·L_L2 + β·L_col + γ·L_off as the paper writes them: L_L2 = Σ_t m_t ‖T̂_t − T_t‖,
    L_col = Σ_t 1[T̂_t ∈ O_t]·1[T_t ∉ O_t], L_off = Σ_t 1[T̂_t ∈ U].

    The indicator terms are step functions of the prediction and so carry no gradient: they
    make the logged objective track the validation statistics, as in the paper, while only
    L_L2 shapes the trajectory.
    """
    traj, gt, valid = out.traj, batch["future_xy"], batch["future_valid"]
    m = valid.to(traj.dtype)
    l2 = (torch.linalg.norm(traj - gt, dim=-1) * m).sum(1).mean()
    with torch.no_grad():
        col = (points_in_boxes(traj, batch["obstacles"], batch["obstacles_valid"])
               & ~points_in_boxes(gt, batch["obstacles"], batch["obstacles_valid"]))
        off = undrivable(traj, batch["masks"][:, 0], resolution)
        col = (col.to(m.dtype) * m).sum(1).mean()
        off = (off.to(m.dtype) * m).sum(1).mean()
    total = weights.adaptive_l2 * l2 + weights.adaptive_col * col + weights.adaptive_off * off
    return {"adaptive": total, "adaptive_l2": l2, "adaptive_col": col, "adaptive_off": off}


def dice_per_mask(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice loss of each mask of (B, Q, h, w): (B, Q)."""
    p = torch.sigmoid(logits).flatten(2)
    t = target.flatten(2)
    inter = (p * t).sum(-1)
    return 1 - (2 * inter + smooth) / (p.sum(-1) + t.sum(-1) + smooth)


def dice_loss(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice over each (B, Q) mask of (B, Q, h, w), averaged."""
    return dice_per_mask(logits, target, smooth).mean()


def sigmoid_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Focal loss (RetinaNet form) on presence logits (B, Q) with 0/1 targets, averaged."""
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p = torch.sigmoid(logits)
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return (a_t * (1 - p_t) ** gamma * ce).mean()


LINE_CLASSES = tuple(MAP_LAYERS.index(name) for name in ("divider", "boundary"))


def map_targets(masks: torch.Tensor, size: int, how: str = "area") -> tuple[torch.Tensor, torch.Tensor]:
    """GT masks (B, Q, S, S) {0, 1} -> targets at the prediction size (B, Q, size, size) and
    class presence (B, Q). ``how`` (``config.MASK_TARGETS``): "area", each cell's covered
    fraction; "lines", the same but 1 in every divider or boundary cell a line crosses."""
    masks = masks.to(torch.float32)
    soft = F.adaptive_avg_pool2d(masks, size)
    if how == "lines":
        lines = list(LINE_CLASSES)
        soft[:, lines] = F.adaptive_max_pool2d(masks[:, lines], size)
    return soft, (masks.flatten(2).amax(-1) > 0).to(torch.float32)


def map_loss(out: MapOutput, masks: torch.Tensor, weights: LossWeights) -> torch.Tensor:
    """Dice on masks + focal on class presence, on the last layer and every earlier layer
    (0 for a head that maps nothing, the ego-status MLP)."""
    if not out.mask_logits:
        return masks.new_zeros((), dtype=torch.float32)
    soft, present = map_targets(masks, out.mask_logits[-1].shape[-1], weights.mask_targets)
    total = masks.new_zeros((), dtype=torch.float32)
    for logits, presence in zip(out.mask_logits, out.presence_logits):
        total = total + weights.dice * dice_loss(logits, soft) + weights.focal * sigmoid_focal_loss(presence, present)
    return total


def occupancy_targets(
    obstacles: torch.Tensor, obstacles_valid: torch.Tensor, size: int, cell_m: float, samples: int = 2
) -> torch.Tensor:
    """The fraction of each cell of a (size × size) ego-centred grid of ``cell_m`` m cells (row 0
    ahead, column 0 left, as ``undrivable``) covered by some valid obstacle box, per future
    step: (B, T, size, size) in [0, 1], estimated on ``samples`` × ``samples`` points per cell.

    obstacles (B, T, K, 5) as x, y, yaw, length, width; obstacles_valid (B, T, K). Each box
    tests only the sample points within its half-diagonal of its centre (testing every point
    against every box cost seconds a batch).
    """
    b, t, k, _ = obstacles.shape
    fine, step = size * samples, cell_m / samples
    half = size * cell_m / 2
    grid = torch.zeros(b, t, fine, fine, dtype=torch.bool, device=obstacles.device)
    if not obstacles_valid.any():
        return obstacles.new_zeros(b, t, size, size)
    reach = 0.5 * torch.linalg.norm(obstacles[..., 3:5][obstacles_valid], dim=-1).max()
    r = int(math.ceil(float(reach) / step)) + 1
    window = torch.arange(-r, r + 1, device=obstacles.device)
    rows = torch.floor((half - obstacles[..., 0]) / step).long().unsqueeze(-1) + window  # (B, T, K, W)
    cols = torch.floor((half - obstacles[..., 1]) / step).long().unsqueeze(-1) + window
    dx = (half - (rows + 0.5) * step - obstacles[..., 0:1]).unsqueeze(-1)  # (B, T, K, W, 1): rows are x
    dy = (half - (cols + 0.5) * step - obstacles[..., 1:2]).unsqueeze(-2)  # (B, T, K, 1, W): columns y
    c, s = torch.cos(obstacles[..., 2]), torch.sin(obstacles[..., 2])
    c, s = c[..., None, None], s[..., None, None]
    inside = ((c * dx + s * dy).abs() <= obstacles[..., 3, None, None] / 2) & (
        (c * dy - s * dx).abs() <= obstacles[..., 4, None, None] / 2
    )  # (B, T, K, W, W)
    rr, cc = rows.unsqueeze(-1).expand_as(inside), cols.unsqueeze(-2).expand_as(inside)
    hit = inside & obstacles_valid[..., None, None] & (rr >= 0) & (rr < fine) & (cc >= 0) & (cc < fine)
    bi = torch.arange(b, device=obstacles.device).view(b, 1, 1, 1, 1).expand_as(inside)
    ti = torch.arange(t, device=obstacles.device).view(1, t, 1, 1, 1).expand_as(inside)
    grid[bi[hit], ti[hit], rr[hit], cc[hit]] = True
    return F.avg_pool2d(grid.to(obstacles.dtype), samples)


def occupied_cells(batch: dict, side: int, resolution: float) -> torch.Tensor:
    """The occupancy branch's targets: (B, T, side, side) 0/1, the cells of the ego-centred grid
    (the BEV's extent, ``resolution`` m per BEV pixel) that some other agent's box touches
    (covers one of ``occupancy_targets``' 2 × 2 sample points) at each future step. Touched, not
    half covered: at 2 m cells a 1.8 m-wide car covers more than half of a cell only where it
    happens to sit on one, so that target was ~0.2 % of the cells and flickered with the
    sub-cell position; a touched cell is where the ego would touch it."""
    cell_m = resolution * batch["masks"].shape[-1] / side
    return (occupancy_targets(batch["obstacles"], batch["obstacles_valid"], side, cell_m) > 0).float()


def occupancy_loss(
    logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, pos_weight: float = 2.13, top_k: float = 0.25
) -> torch.Tensor:
    """UniAD's occupancy loss: FIERY's binary segmentation loss (BCE with ``pos_weight`` on the
    occupied cells, averaged over only the ``top_k`` fraction of each step's hardest cells) plus
    soft Dice over each step's grid, both over the ``valid`` steps only. logits and target
    (B, T, h, w), target in [0, 1]; valid (B, T) bool, False past the episode's end (no agent is
    recorded there, so its empty grid says nothing); UniAD's settings (pos_weight 2.13, top 25 %).

    Occupied cells are ~0.5 % of the grid. A mean BCE over every cell lets the branch settle on
    that base rate (it did: every prediction under 0.02 after 8 epochs, occupancy IoU 0); a
    focal loss summed and divided by the occupied area still left every prediction under 0.3
    after 200 steps. Keeping the hardest quarter of the cells keeps every occupied cell and the
    empty cells next to agents in the mean, and drops the easy empty road."""
    ce = F.binary_cross_entropy_with_logits(
        logits, target, pos_weight=logits.new_tensor(pos_weight), reduction="none"
    ).flatten(2)
    k = max(1, int(round(top_k * ce.shape[-1])))
    per_step = ce.topk(k, dim=-1).values.mean(-1) + dice_per_mask(logits, target)  # (B, T)
    return (per_step * valid).sum() / valid.sum().clamp(min=1)


def total_loss(out: MapOutput, batch: dict, weights: LossWeights, resolution: float) -> dict[str, torch.Tensor]:
    """Every term and their weighted sum under "loss"."""
    terms = {
        "map": map_loss(out, batch["masks"], weights),
        "ade": ade_loss(out.traj, batch["future_xy"], batch["future_valid"]),
        "collision": sum(
            weight
            * collision_loss(
                out.traj, batch["future_yaw"], batch["future_valid"], batch["obstacles"], batch["obstacles_valid"], margin
            )
            for margin, weight in COLLISION_TERMS[weights.collision_terms]
        ),
    }
    if out.occupancy_logits is not None:
        target = occupied_cells(batch, out.occupancy_logits.shape[-1], resolution)
        terms["occupancy"] = occupancy_loss(out.occupancy_logits, target, batch["future_valid"])
    terms.update(adaptive_loss(out, batch, weights, resolution))
    if out.sigma is not None:  # the decoder's Gaussian is over each step's displacement (traj is their running sum)
        start = out.traj.new_zeros(out.traj[:, :1].shape)
        valid = batch["future_valid"]
        terms["gaussian_nll"] = gaussian_nll_loss(
            torch.diff(out.traj, dim=1, prepend=start),
            out.sigma,
            out.rho,
            torch.diff(batch["future_xy"], dim=1, prepend=start),
            valid & torch.cat([valid[:, :1], valid[:, :-1]], dim=1),
        )
    terms["loss"] = (
        weights.map * terms["map"] + weights.ade * terms["ade"] + weights.collision * terms["collision"] + terms["adaptive"]
    )
    if "occupancy" in terms:
        terms["loss"] = terms["loss"] + weights.occupancy * terms["occupancy"]
    if weights.gaussian_nll:  # 0: σ and ρ unsupervised (and an overflowing σ harmless)
        terms["loss"] = terms["loss"] + weights.gaussian_nll * terms["gaussian_nll"]
    return terms
