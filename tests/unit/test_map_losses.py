"""MAP losses: exact rotated-box overlap, masks and the training objective."""

import math

import numpy as np
import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.map.config import LossWeights, get_config
from policies.map.losses import (
    ade_loss,
    box_corners,
    collision_loss,
    convex_intersection_area,
    gaussian_nll_loss,
    map_targets,
    occupancy_loss,
    occupancy_targets,
    points_in_boxes,
    total_loss,
    undrivable,
)
from policies.map.model import MapNet

f = st.floats(-4, 4, allow_nan=False)
size = st.floats(0.5, 6, allow_nan=False)
yaw = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(f, f, yaw, size, size, f, f, yaw, size, size)
def test_intersection_area_matches_shapely(x1, y1, h1, l1, w1, x2, y2, h2, l2, w2):
    t = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    a = box_corners(t(x1, y1), t(h1)[0], t(l1)[0], t(w1)[0])
    b = box_corners(t(x2, y2), t(h2)[0], t(l2)[0], t(w2)[0])
    want = shapely.Polygon(a.numpy()).intersection(shapely.Polygon(b.numpy())).area
    assert float(convex_intersection_area(a, b)) == pytest.approx(want, abs=1e-4)


def test_disjoint_boxes_give_zero_and_identical_boxes_their_area():
    a = box_corners(torch.zeros(2), torch.tensor(0.2), torch.tensor(4.0), torch.tensor(2.0))
    far = box_corners(torch.tensor([10.0, 0.0]), torch.tensor(1.0), torch.tensor(4.0), torch.tensor(2.0))
    assert float(convex_intersection_area(a, far)) == 0.0
    assert float(convex_intersection_area(a, a)) == pytest.approx(8.0, abs=1e-4)


def test_area_gradient_pushes_boxes_apart():
    xy = torch.tensor([1.0, 0.5], requires_grad=True)
    a = box_corners(torch.zeros(2), torch.tensor(0.0), torch.tensor(4.0), torch.tensor(2.0))
    b = box_corners(xy, torch.tensor(0.0), torch.tensor(4.0), torch.tensor(2.0))
    convex_intersection_area(a, b).backward()
    assert xy.grad[0] < 0 and xy.grad[1] < 0  # overlap shrinks as b moves away (+x, +y)


def _batch(b=2, t=10, k=3):
    g = torch.Generator().manual_seed(0)
    return {
        "future_xy": torch.cumsum(torch.rand(b, t, 2, generator=g), 1),
        "future_yaw": torch.zeros(b, t),
        "future_valid": torch.ones(b, t, dtype=torch.bool),
        "obstacles": torch.tensor([30.0, 30.0, 0.0, 5.0, 2.0]).expand(b, t, k, 5).clone(),
        "obstacles_valid": torch.ones(b, t, k, dtype=torch.bool),
        "masks": torch.ones(b, 4, 200, 200, dtype=torch.uint8),
        "bev": (torch.rand(b, 5, 200, 200, generator=g) > 0.9).float(),
        "ego_status": torch.randn(b, 5, generator=g),
        "command": torch.tensor([0, 2])[:b],
    }


def test_collision_loss_counts_masked_overlap_only():
    batch = _batch(b=1, t=2, k=1)
    traj = torch.zeros(1, 2, 2)
    batch["obstacles"][0, :, 0, :2] = torch.tensor([1.0, 0.0])  # overlaps the ego box by 4 × 2
    loss = collision_loss(traj, batch["future_yaw"], batch["future_valid"], batch["obstacles"], batch["obstacles_valid"])
    assert float(loss) == pytest.approx(2 * 4.0 * 2.0, abs=1e-4)
    batch["future_valid"][0, 1] = False
    batch["obstacles_valid"][0, 0, 0] = False
    loss = collision_loss(traj, batch["future_yaw"], batch["future_valid"], batch["obstacles"], batch["obstacles_valid"])
    assert float(loss) == 0.0


def test_a_collision_margin_enlarges_the_ego_box_in_length_and_width():
    # A 1 x 1 m box centred 3 m ahead touches the 5 x 2 m ego box: no overlap. The ego box grown
    # by 0.5 m (5.5 m long) overlaps it by 0.25 x 1 m, by 1.0 m (6 m long) by 0.5 x 1 m.
    batch = _batch(b=1, t=1, k=1)
    batch["obstacles"][0, 0, 0] = torch.tensor([3.0, 0.0, 0.0, 1.0, 1.0])
    args = (torch.zeros(1, 1, 2), batch["future_yaw"], batch["future_valid"], batch["obstacles"], batch["obstacles_valid"])
    assert [float(collision_loss(*args, margin_m=m)) for m in (0.0, 0.5, 1.0)] == pytest.approx([0.0, 0.25, 0.5], abs=1e-5)
    # A 1 x 1 box 1.75 m to the side: the width grows too (2.5 m wide: touching; 3 m wide: 0.25 x 1)
    batch["obstacles"][0, 0, 0] = torch.tensor([0.0, 1.75, 0.0, 1.0, 1.0])
    assert [float(collision_loss(*args, margin_m=m)) for m in (0.5, 1.0)] == pytest.approx([0.0, 0.25], abs=1e-5)


def test_the_univ2x_collision_objective_is_three_weighted_margins():
    torch.manual_seed(0)
    batch = _batch(b=1, t=10, k=1)
    batch["obstacles"][0, :, 0] = torch.tensor([3.0, 0.0, 0.0, 1.0, 1.0])
    batch["future_valid"][0, 1:] = False  # one future step counts
    model = MapNet(get_config("small"))
    out = model(batch["bev"], batch["ego_status"], batch["command"])
    out.traj.data.zero_()  # the ego at its origin
    single = total_loss(out, batch, LossWeights(), 0.512)["collision"]
    univ2x = total_loss(out, batch, LossWeights(collision=1.0, collision_terms="univ2x"), 0.512)["collision"]
    assert float(single) == pytest.approx(0.0, abs=1e-5)
    assert float(univ2x) == pytest.approx(2.5 * 0.0 + 1.0 * 0.25 + 0.25 * 0.5, abs=1e-5)
    with pytest.raises(ValueError, match="collision_terms must be one of single, univ2x"):
        LossWeights(collision_terms="uniad")


def test_the_gaussian_nll_of_a_step_is_the_bivariate_normal_density():
    one = torch.ones(1, 1, 2)
    valid = torch.ones(1, 1, dtype=torch.bool)
    log2pi = math.log(2 * math.pi)
    # on the mean, unit sigmas, no correlation: -log(1 / 2pi)
    assert float(gaussian_nll_loss(one, one, torch.zeros(1, 1), one, valid)) == pytest.approx(log2pi)
    # 1 m off in x with sigma (2, 1): log(2pi) + log 2 + (1/2)^2 / 2
    got = gaussian_nll_loss(torch.zeros(1, 1, 2), torch.tensor([[[2.0, 1.0]]]), torch.zeros(1, 1), torch.tensor([[[1.0, 0.0]]]), valid)
    assert float(got) == pytest.approx(log2pi + math.log(2.0) + 0.125)
    # correlation 0.5, residual (1, 1), unit sigmas: 0.5 log(0.75) + (1 + 1 - 1) / (2 * 0.75)
    got = gaussian_nll_loss(torch.zeros(1, 1, 2), torch.ones(1, 1, 2), torch.full((1, 1), 0.5), torch.ones(1, 1, 2), valid)
    assert float(got) == pytest.approx(log2pi + 0.5 * math.log(0.75) + 1 / 1.5)
    # a step without ground truth does not count
    two = torch.tensor([[[0.0, 0.0], [5.0, 5.0]]])
    got = gaussian_nll_loss(torch.zeros(1, 2, 2), torch.ones(1, 2, 2), torch.zeros(1, 2), two, torch.tensor([[True, False]]))
    assert float(got) == pytest.approx(log2pi)


def test_the_gaussian_nll_enters_the_objective_only_with_a_weight():
    torch.manual_seed(0)
    batch = _batch()
    model = MapNet(get_config("small"))
    last = [m for m in model.decoder.modules() if isinstance(m, torch.nn.Linear)][-1]
    sigma_rho = torch.arange(last.out_features).view(-1, 5)[:, 2:].flatten()  # each step: mu x, y, sigma x, y, rho
    grads = []
    for weight in (0.0, 0.5):
        model.zero_grad()
        terms = total_loss(model(batch["bev"], batch["ego_status"], batch["command"]), batch, LossWeights(gaussian_nll=weight), 0.512)
        terms["loss"].backward()
        grads.append((float(terms["loss"]), float(terms["gaussian_nll"]), float(last.weight.grad[sigma_rho].abs().sum())))
    (off, nll, off_grad), (on, _, on_grad) = grads
    assert on == pytest.approx(off + 0.5 * nll, rel=1e-5)
    assert off_grad == 0.0 and on_grad > 0.0  # sigma and rho learn only from the NLL


def test_the_mean_head_is_trained_by_the_same_objective_without_an_nll_term():
    import dataclasses

    torch.manual_seed(0)
    batch = _batch()
    gaussian, mean = (MapNet(dataclasses.replace(get_config("small"), plan_head=h)) for h in ("gaussian", "mean"))
    terms = {h: total_loss(m(batch["bev"], batch["ego_status"], batch["command"]), batch, LossWeights(), 0.512)
             for h, m in (("gaussian", gaussian), ("mean", mean))}
    assert set(terms["gaussian"]) - set(terms["mean"]) == {"gaussian_nll"}
    terms["mean"]["loss"].backward()
    assert mean.decoder[-1].weight.grad.abs().sum() > 0


def _boxes(*rows, valid=None):
    """(1, 1, K, 5) obstacles from K (x, y, yaw, length, width) rows, all valid unless given."""
    obstacles = torch.tensor(rows, dtype=torch.float32).view(1, 1, len(rows), 5)
    flags = torch.ones(1, 1, len(rows), dtype=torch.bool) if valid is None else torch.tensor(valid).view(1, 1, -1)
    return obstacles, flags


def test_occupancy_targets_are_the_covered_fraction_of_each_cell():
    """A 4 × 4 grid of 1 m cells: row 0 spans x in [1, 2] (ahead), column 0 y in [1, 2] (left)."""
    full = occupancy_targets(*_boxes([0.5, 0.5, 0.0, 1.0, 1.0]), 4, 1.0)[0, 0]
    want = torch.zeros(4, 4)
    want[1, 1] = 1.0  # x in [0, 1], y in [0, 1]
    assert torch.equal(full, want)
    half = occupancy_targets(*_boxes([0.5, 0.75, 0.0, 1.0, 0.5]), 4, 1.0, samples=4)[0, 0]
    want[1, 1] = 0.5  # the box covers y in [0.5, 1]: half the cell
    assert torch.equal(half, want)
    # 2 m along x, 1 m wide; turned by 90 degrees it lies along y instead
    along_x = occupancy_targets(*_boxes([0.0, 0.5, 0.0, 2.0, 1.0]), 4, 1.0)[0, 0]
    along_y = occupancy_targets(*_boxes([0.5, 0.0, math.pi / 2, 2.0, 1.0]), 4, 1.0)[0, 0]
    assert along_x.nonzero().tolist() == [[1, 1], [2, 1]] and along_y.nonzero().tolist() == [[1, 1], [1, 2]]
    # an invalid box marks nothing, nor does one off the grid; overlapping boxes do not add up
    assert occupancy_targets(*_boxes([0.5, 0.5, 0.0, 1.0, 1.0], valid=[False]), 4, 1.0).sum() == 0
    assert occupancy_targets(*_boxes([30.0, 0.0, 0.0, 1.0, 1.0]), 4, 1.0).sum() == 0
    assert occupancy_targets(*_boxes([0.5, 0.5, 0.0, 1.0, 1.0], [0.5, 0.5, 0.0, 1.0, 1.0]), 4, 1.0).max() == 1.0


def test_occupancy_targets_agree_with_testing_every_point_against_every_box():
    g = torch.Generator().manual_seed(3)
    b, t, k, size, cell = 2, 3, 5, 20, 2.048
    obstacles = torch.stack(
        [torch.rand(b, t, k, generator=g) * 50 - 25, torch.rand(b, t, k, generator=g) * 50 - 25,
         torch.rand(b, t, k, generator=g) * 6.3, 3 + 9 * torch.rand(b, t, k, generator=g), 1.5 + torch.rand(b, t, k, generator=g)],
        dim=-1,
    )
    valid = torch.rand(b, t, k, generator=g) > 0.3
    got = occupancy_targets(obstacles, valid, size, cell, samples=2)
    centres = size * cell / 2 - (torch.arange(2 * size) + 0.5) * cell / 2  # sample points along x (rows) and y (cols)
    x, y = torch.meshgrid(centres, centres, indexing="ij")
    points = torch.stack([x, y], -1).view(1, 1, -1, 2).expand(b, t, -1, 2)
    boxes = box_corners(obstacles[..., :2], obstacles[..., 2], obstacles[..., 3], obstacles[..., 4])  # (B, T, K, 4, 2)
    edges = torch.roll(boxes, -1, dims=-2) - boxes
    rel = points.unsqueeze(2).unsqueeze(-2) - boxes.unsqueeze(3)  # (B, T, K, P, 4, 2)
    inside = (edges.unsqueeze(3)[..., 0] * rel[..., 1] - edges.unsqueeze(3)[..., 1] * rel[..., 0] >= 0).all(-1)
    covered = (inside & valid.unsqueeze(-1)).any(2).float().view(b, t, 2 * size, 2 * size)
    want = torch.nn.functional.avg_pool2d(covered, 2)
    assert want.sum() > 10  # boxes do land on the grid
    assert torch.equal(got, want)


def test_the_occupancy_loss_is_top_k_weighted_bce_plus_dice():
    """At p = 0.5 everywhere, 2 occupied cells of 100: BCE is 2.13 · ln 2 on an occupied cell and
    ln 2 on a free one; the top 25 cells are the 2 occupied and 23 free; Dice is
    1 - (2 · 1 + 1) / (50 + 2 + 1)."""
    target = torch.zeros(1, 1, 10, 10)
    target[0, 0, 0, :2] = 1.0
    got = occupancy_loss(torch.zeros(1, 1, 10, 10), target, torch.ones(1, 1, dtype=torch.bool))
    assert float(got) == pytest.approx((2 * 2.13 + 23) * math.log(2) / 25 + 1 - 3 / 53, rel=1e-5)
    # Free cells predicted confidently free drop out of the mean: with 90 of the 98 at logit -20,
    # the top 25 are the 2 occupied, the 8 uncertain free cells and 15 near-zero ones.
    logits = torch.zeros(1, 1, 10, 10)
    logits.view(-1)[10:] = -20.0
    easy = math.log1p(math.exp(-20.0))
    want_bce = (2 * 2.13 * math.log(2) + 8 * math.log(2) + 15 * easy) / 25
    p = torch.sigmoid(logits)
    want_dice = 1 - (2 * float(p[0, 0, 0, :2].sum()) + 1) / (float(p.sum()) + 2 + 1)
    assert float(occupancy_loss(logits, target, torch.ones(1, 1, dtype=torch.bool))) == pytest.approx(
        want_bce + want_dice, rel=1e-5)
    # A step past the episode's end counts for nothing: appended to the first, the mean is the same.
    two = torch.cat([logits, torch.zeros_like(logits)], dim=1)
    valid = torch.tensor([[True, False]])
    assert float(occupancy_loss(two, torch.cat([target, torch.zeros_like(target)], dim=1), valid)) == pytest.approx(
        want_bce + want_dice, rel=1e-5)


def test_only_the_collision_aware_head_has_an_occupancy_term():
    torch.manual_seed(0)
    batch = _batch()
    batch["obstacles"][..., :2] = torch.tensor([8.0, 0.0])  # on the grid, ahead
    with torch.no_grad():
        out = MapNet(get_config("small", "occ"))(batch["bev"], batch["ego_status"], batch["command"])
        on, off = (total_loss(out, batch, LossWeights(occupancy=w), 0.512) for w in (1.0, 0.0))
        plain = MapNet(get_config("small"))(batch["bev"], batch["ego_status"], batch["command"])
        assert "occupancy" not in total_loss(plain, batch, LossWeights(), 0.512)
    assert float(on["occupancy"]) > 0
    assert float(on["loss"]) == pytest.approx(float(off["loss"]) + float(on["occupancy"]), rel=1e-5)


def test_line_targets_mark_every_cell_a_line_crosses():
    """One 4 × 4-pixel cell: a one-pixel line covers a quarter of it (area 0.25, under the
    IoU's 0.5 threshold); as a line target the cell is 1. Drivable and crosswalk stay areas."""
    masks = torch.zeros(1, 4, 4, 4, dtype=torch.uint8)
    masks[0, :, :, 0] = 1  # every class: the left column of pixels
    area, present = map_targets(masks, 1)
    lines, _ = map_targets(masks, 1, "lines")
    assert area.flatten().tolist() == [0.25] * 4 and present.flatten().tolist() == [1.0] * 4
    assert lines.flatten().tolist() == [0.25, 1.0, 0.25, 1.0]  # drivable, divider, crosswalk, boundary
    with pytest.raises(ValueError, match="mask_targets must be one of area, lines"):
        LossWeights(mask_targets="thick")


def test_ade_uses_the_validity_mask():
    gt = torch.zeros(1, 4, 2)
    pred = torch.tensor([[[3.0, 4.0], [0, 0], [0, 0], [100.0, 0]]])
    valid = torch.tensor([[True, True, True, False]])
    assert float(ade_loss(pred, gt, valid)) == pytest.approx(5.0 / 3)


def test_indicator_helpers():
    obstacles = torch.tensor([[[[10.0, 0.0, 0.0, 4.0, 2.0]]]])
    inside = points_in_boxes(torch.tensor([[[10.5, 0.5]]]), obstacles, torch.ones(1, 1, 1, dtype=torch.bool))
    outside = points_in_boxes(torch.tensor([[[13.0, 0.0]]]), obstacles, torch.ones(1, 1, 1, dtype=torch.bool))
    assert inside.item() and not outside.item()
    drivable = torch.zeros(1, 200, 200)
    drivable[0, :100] = 1  # everything ahead of the ego is road
    assert undrivable(torch.tensor([[[10.0, 0.0], [-10.0, 0.0], [80.0, 0.0]]]), drivable, 0.512).tolist() == [[False, True, True]]


def test_overfitting_a_tiny_batch_drives_the_loss_down():
    torch.manual_seed(0)
    model = MapNet(get_config("small"))
    batch = _batch()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        terms = total_loss(model(batch["bev"], batch["ego_status"], batch["command"]), batch, LossWeights(), 0.512)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        losses.append(float(terms["ade"].detach()))
    assert losses[-1] < 0.3 * losses[0]


def test_total_loss_has_every_term():
    torch.manual_seed(0)
    batch = _batch()
    terms = total_loss(MapNet(get_config("small"))(batch["bev"], batch["ego_status"], batch["command"]), batch, LossWeights(), 0.512)
    assert {"map", "ade", "collision", "adaptive", "adaptive_l2", "adaptive_col", "adaptive_off", "loss"} <= set(terms)
    assert all(torch.isfinite(v) for v in terms.values())
    assert not terms["adaptive_col"].requires_grad and not terms["adaptive_off"].requires_grad


def test_lateral_shift_moves_rasters_and_targets_consistently():
    """An ego 2 cells (1.024 m) to the left sees the world 2 columns to the right (column 0
    is far left) and its path 1.024 m to its right; a right shift is the mirror image."""
    import numpy as np

    from policies.map.train import shift_laterally

    bev = np.zeros((2, 1, 4, 6), np.uint8)
    bev[:, 0, :, 2] = 1  # a line along the ego's heading, column 2
    batch = {
        "bev": bev,
        "masks": bev.copy(),
        "future_xy": np.tile(np.array([[1.0, 0.0], [2.0, 0.5]], np.float32), (2, 1, 1)),
        "obstacles": np.zeros((2, 2, 1, 5), np.float32),
    }
    out = shift_laterally(batch, np.array([2, -3]), 0.512)
    assert out["bev"][0, 0, 0].tolist() == [0, 0, 0, 0, 1, 0]
    assert out["bev"][1, 0, 0].tolist() == [0, 0, 0, 0, 0, 0]  # column 2 - 3 leaves the grid
    assert (out["masks"] == out["bev"]).all()
    assert out["future_xy"][0, :, 1] == pytest.approx([-1.024, -0.524])
    assert out["future_xy"][1, :, 1] == pytest.approx([1.536, 2.036])
    assert out["future_xy"][:, :, 0] == pytest.approx(batch["future_xy"][:, :, 0])  # along the heading: unchanged
    assert out["obstacles"][0, :, 0, 1] == pytest.approx([-1.024, -1.024])
    assert batch["bev"][0, 0, 0, 2] == 1  # the input batch is left as it was


def test_speed_dropout_zeroes_the_chosen_samples_speed_and_acceleration_only():
    import numpy as np

    from policies.map.train import drop_speed

    status = np.arange(15, dtype=np.float32).reshape(3, 5) + 1  # speed, accel_lon, accel_lat, yaw_rate, heading
    batch = {"ego_status": status, "future_xy": np.ones((3, 10, 2), np.float32)}
    out = drop_speed(batch, np.array([True, False, True]))
    assert out["ego_status"].tolist() == [[0, 0, 3, 4, 5], [6, 7, 8, 9, 10], [0, 0, 13, 14, 15]]
    assert out["future_xy"] is batch["future_xy"]  # the targets are the real ones
    assert batch["ego_status"][0, 0] == 1  # the input batch is left as it was


def test_speed_noise_moves_the_speed_reading_alone():
    import numpy as np

    from policies.map.train import noise_speed

    status = np.arange(10, dtype=np.float32).reshape(2, 5) + 1
    batch = {"ego_status": status, "future_xy": np.ones((2, 10, 2), np.float32)}
    out = noise_speed(batch, np.array([0.5, -2.0]))
    assert out["ego_status"].tolist() == [[1.5, 2, 3, 4, 5], [4, 7, 8, 9, 10]]
    assert out["future_xy"] is batch["future_xy"] and batch["ego_status"][0, 0] == 1


def test_speed_dropout_can_be_kept_to_slow_samples():
    import numpy as np

    from policies.map.train import speed_dropped

    speed = np.array([0.0, 1.0, 5.0, 10.0, 0.5])
    everyone = speed_dropped(speed, np.random.default_rng(0), 1.0, np.inf)
    slow = speed_dropped(speed, np.random.default_rng(0), 1.0, 2.0)
    assert everyone.all() and slow.tolist() == [True, True, False, False, True]
    assert not speed_dropped(speed, np.random.default_rng(0), 0.0, np.inf).any()
    draws = np.random.default_rng(1).random(5) < 0.5
    assert (speed_dropped(speed, np.random.default_rng(1), 0.5, 2.0) == (draws & (speed < 2.0))).all()


def test_a_start_sample_is_slow_and_labelled_to_go():
    import numpy as np

    from policies.map.train import start_samples

    speed = np.array([0.5, 0.5, 0.5, 3.0, 0.9])
    end = np.array([[0.0, 6.0], [0.0, 4.9], [0.0, 20.0], [0.0, 20.0], [3.0, 4.0]])  # 6, 4.9, 20, 20, 5 m away
    future = np.zeros((5, 10, 2)) + end[:, None]
    valid = np.ones((5, 10), bool)
    valid[2, -1] = False  # the episode ends before 5 s: its plan's end is unknown
    assert start_samples(speed, future, valid, 1.0).tolist() == [True, False, False, False, True]
    assert start_samples(speed, future, valid, 0.5).tolist() == [False] * 5  # slower than 0.5 m/s: none
