import math

import pytest
import torch

from ctadepth_ref.geometry import pose_to_rt
from ctadepth_ref.losses import (abs_rel, depth_loss, gamma_weights, pose_loss, pose_view_loss,
                                 project_normalised)


def test_gamma_weights_dro_form():
    w = gamma_weights(4)
    raw = [0.85 ** 3, 0.85 ** 2, 0.85, 1.0]
    assert w == pytest.approx([r / sum(raw) for r in raw])
    assert sum(w) == pytest.approx(1.0)
    assert w[-1] > w[0]  # the last stage weighs most


def _gt(B=2, H=8, W=12, depth=5.0):
    return torch.full((B, 1, H, W), depth)


def test_depth_loss_perfect_is_zero():
    gt = torch.rand(2, 1, 8, 12) * 30 + 1
    pred = [1.0 / gt] * 4
    total, per = depth_loss(pred, gt)
    assert float(total) == 0.0 and all(float(p) == 0 for p in per)


def test_depth_loss_value_and_weights():
    gt = _gt(depth=4.0)  # inv 0.25
    pred = [torch.full_like(gt, 0.25 + e) for e in (0.4, 0.3, 0.2, 0.1)]
    total, per = depth_loss(pred, gt)
    assert [float(p) for p in per] == pytest.approx([0.4, 0.3, 0.2, 0.1], abs=1e-6)
    w = gamma_weights(4)
    assert float(total) == pytest.approx(sum(wi * e for wi, e in zip(w, (0.4, 0.3, 0.2, 0.1))),
                                         abs=1e-6)


def test_depth_loss_mask():
    gt = _gt(depth=4.0)
    gt[:, :, :2] = 0.0       # no depth
    gt[:, :, 2:4] = 100.0    # beyond 80 m
    gt[:, :, 4:5] = 0.1      # closer than 0.2 m
    pred = torch.full_like(gt, 0.25)
    pred[:, :, :5] = 123.0   # garbage only where GT is invalid
    total, per = depth_loss([pred], gt)
    assert float(total) == 0.0
    # configurable range: with max_depth 200 the 100 m rows count
    total, _ = depth_loss([pred], gt, max_depth=200.0)
    assert float(total) > 0
    # the loss is a masked mean: error e on valid pixels gives e whatever their count
    pred2 = torch.full_like(gt, 0.25 + 0.05)
    _, per = depth_loss([pred2], gt)
    assert float(per[0]) == pytest.approx(0.05, abs=1e-6)


def test_depth_loss_all_invalid_is_zero_not_nan():
    gt = torch.zeros(1, 1, 4, 4)
    total, _ = depth_loss([torch.rand(1, 1, 4, 4, requires_grad=True)], gt)
    assert float(total) == 0.0
    total.backward()


def _k(B=2, H=8, W=12):
    return torch.tensor([[10.0, 10.0, (W - 1) / 2, (H - 1) / 2]] * B)


def _T(pose):
    R, t = pose_to_rt(pose)
    T = torch.eye(4).repeat(pose.shape[0], 1, 1)
    T[:, :3, :3], T[:, :3, 3] = R, t
    return T


def test_projection_identity_is_pixel_grid():
    B, H, W = 1, 8, 12
    g, z = project_normalised(_gt(B, H, W), _k(B, H, W), torch.eye(3)[None], torch.zeros(1, 3))
    assert float(g[0, 0, 0, 0]) == pytest.approx(-1) and float(g[0, -1, -1, 1]) == pytest.approx(1)
    assert torch.allclose(z, torch.full_like(z, 5.0))


def test_pose_loss_perfect_is_zero_and_value():
    B, H, W = 2, 8, 12
    depth, k = _gt(B, H, W), _k(B, H, W)
    p_gt = torch.tensor([[0.1, 0.0, 0.2, 0.0, 0.01, 0.0]] * B)
    T = _T(p_gt)
    ok = torch.ones(B, dtype=torch.bool)
    assert float(pose_view_loss(p_gt, T, depth, k, ok)) == pytest.approx(0.0, abs=1e-6)
    # pure x-translation error dx at depth z (no z motion): du = fx dx / z pixels everywhere,
    # normalised 2 du / (W - 1); y unchanged -> loss = mean over (x, y) = du_n / 2
    p_id = torch.zeros(B, 6)
    p_dx = torch.tensor([[0.05, 0, 0, 0, 0, 0]] * B)
    loss = pose_view_loss(p_dx, _T(p_id), depth, k, ok)
    du_n = 2 * 10.0 * 0.05 / 5.0 / (W - 1)
    # points pushed out of bounds by the shift are masked out; the rest all have error du_n
    assert float(loss) == pytest.approx(du_n / 2, rel=1e-5)


def test_pose_loss_clamp_and_bounds():
    B, H, W = 1, 8, 12
    depth, k = _gt(B, H, W), _k(B, H, W)
    ok = torch.ones(B, dtype=torch.bool)
    # a huge error moves every point out of bounds -> no valid point -> 0
    p_far = torch.tensor([[10.0, 0, 0, 0, 0, 0]])
    assert float(pose_view_loss(p_far, _T(torch.zeros(1, 6)), depth, k, ok)) == 0.0
    # depth outside (0.2, 20) is masked
    far = _gt(B, H, W, depth=30.0)
    p_dx = torch.tensor([[0.05, 0, 0, 0, 0, 0]])
    assert float(pose_view_loss(p_dx, _T(torch.zeros(1, 6)), far, k, ok)) == 0.0
    # each coordinate difference is clamped to 1: tiny depth, in bounds under both poses only
    # for the pixels that stay inside -> the value is at most 1
    near = _gt(B, H, W, depth=0.3)
    v = float(pose_view_loss(torch.tensor([[0.02, 0, 0, 0, 0, 0]]), _T(torch.zeros(1, 6)),
                             near, k, ok))
    assert 0 < v <= 1.0


def test_pose_loss_views_gamma_and_no_pose():
    B, H, W = 2, 8, 12
    depth, k = _gt(B, H, W), _k(B, H, W)
    offsets = [-2, -1, 1]
    gt_p = {o: torch.tensor([[0.02 * o, 0, 0.1 * o, 0, 0, 0]] * B) for o in offsets}
    gt_T = torch.stack([_T(gt_p[o]) for o in offsets], dim=1)
    has = torch.ones(B, dtype=torch.bool)
    perfect = [dict(gt_p)] + [{o: gt_p[o] for o in (-1, 1)}] * 3
    total, per = pose_loss(perfect, gt_T, offsets, has, depth, k)
    assert float(total) == pytest.approx(0.0, abs=1e-6)
    # error only on view +1 of the last stage: that output's loss = half the view loss
    bad = {o: gt_p[o].clone() for o in (-1, 1)}
    bad[1] = bad[1] + torch.tensor([0.05, 0, 0, 0, 0, 0])
    outs = perfect[:3] + [bad]
    total, per = pose_loss(outs, gt_T, offsets, has, depth, k)
    view = pose_view_loss(bad[1], gt_T[:, 2], depth, k, has)
    assert float(per[3]) == pytest.approx(float(view) / 2, rel=1e-5)
    assert float(total) == pytest.approx(gamma_weights(4)[3] * float(view) / 2, rel=1e-5)
    # samples without GT pose do not count; a batch without any gives 0 (connected to the graph)
    half = torch.tensor([True, False])
    p_req = {o: (gt_p[o] + 0.05).requires_grad_() for o in (-1, 1)}
    _, per_h = pose_loss([p_req], gt_T, offsets, half, depth, k)
    _, per_a = pose_loss([p_req], gt_T, offsets, has, depth, k)
    assert float(per_h[0]) == pytest.approx(float(per_a[0]), rel=1e-5)  # identical samples
    total0, _ = pose_loss([p_req], gt_T, offsets, torch.zeros(B, dtype=torch.bool), depth, k)
    assert float(total0) == 0.0
    total0.backward()
    assert p_req[1].grad is not None and float(p_req[1].grad.abs().sum()) == 0.0


def test_abs_rel_median_scaling():
    g = torch.tensor([2.0, 4.0, 8.0])
    valid = torch.ones(3, dtype=torch.bool)
    v, n = abs_rel(g * 3.0, g, valid, median_scale=True)
    assert n == 3 and v == pytest.approx(0.0, abs=1e-6)
    v, _ = abs_rel(g * 3.0, g, valid, median_scale=False)
    assert v == pytest.approx(2.0)
    v, n = abs_rel(g, g, torch.zeros(3, dtype=torch.bool), True)
    assert math.isnan(v) and n == 0


def test_depth_loss_dynamic_weight():
    gt = _gt(B=1, depth=4.0)
    mask = torch.zeros_like(gt)
    mask[..., :3] = 1.0  # 3 of 12 columns dynamic
    pred = torch.full_like(gt, 0.25)
    pred[..., :3] += 0.1  # error only on dynamic pixels
    _, per1 = depth_loss([pred], gt)
    assert float(per1[0]) == pytest.approx(0.1 * 3 / 12, rel=1e-5)
    _, per5 = depth_loss([pred], gt, dyn_mask=mask, dyn_weight=5.0)
    assert float(per5[0]) == pytest.approx(0.1 * 15 / (15 + 9), rel=1e-5)
    _, same = depth_loss([pred], gt, dyn_mask=mask, dyn_weight=1.0)
    assert float(same[0]) == float(per1[0])
