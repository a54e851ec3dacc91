"""Supervised training losses (spec section 2 "Training [DRO]").

* ``gamma_weights(n)``: w_k = gamma^(n-1-k) / sum, k = 0 (initial prediction) .. n-1 (last stage);
  with n = m + 1 outputs this is DRO's 0.85^(4-1-k) for m = 3.
* ``depth_loss``: L1 on inverse depth over the pixels with 1/max_depth < 1/gt < 1/min_depth
  (defaults 80 m, 0.2 m), a masked mean per output (DRO divides the masked sum by the pixel count
  instead; with sparse KITTI GT that only rescales the loss), gamma-weighted.
* ``pose_loss``: the GT-depth points of the reference frame (full resolution, network input size)
  are projected into each neighbour with the predicted and with the GT pose, in normalised
  [-1, 1] coordinates (2u/(W-1) - 1, the warp's convention); the absolute difference of each
  coordinate is clamped to 1; points count where both projections are inside [-1, 1] (both
  coordinates), the GT depth is in (min_depth, max_depth) (defaults 0.2, 20 m = 80 / 4) and the
  sample has a GT pose; masked mean per view, mean over the views of that output, gamma-weighted.
  Output 0 (initial poses) covers every offset of refine ∪ lge; the stage outputs the refined
  offsets.
"""
from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import torch

from .geometry import pose_to_rt

GAMMA = 0.85


def gamma_weights(n: int, gamma: float = GAMMA) -> List[float]:
    w = [gamma ** (n - 1 - k) for k in range(n)]
    s = sum(w)
    return [x / s for x in w]


def depth_valid_mask(gt_depth: torch.Tensor, min_depth: float = 0.2, max_depth: float = 80.0):
    gt_inv = torch.where(gt_depth > 0, 1.0 / gt_depth.clamp(min=1e-6), torch.zeros_like(gt_depth))
    valid = (gt_inv > 1.0 / max_depth) & (gt_inv < 1.0 / min_depth)
    return gt_inv, valid


def depth_loss(invd_full: Sequence[torch.Tensor], gt_depth: torch.Tensor, min_depth: float = 0.2,
               max_depth: float = 80.0, gamma: float = GAMMA, dyn_mask: torch.Tensor = None,
               dyn_weight: float = 1.0) -> Tuple[torch.Tensor, List[torch.Tensor]]:
    """invd_full: predictions (B, 1, H, W) at the GT size, [init, stage 1..m].
    Optional (not in the spec; default off): pixels of ``dyn_mask`` weigh ``dyn_weight`` in the
    (then weighted) masked mean.
    Returns (weighted total, per-output losses)."""
    gt_inv, valid = depth_valid_mask(gt_depth, min_depth, max_depth)
    vf = valid.to(gt_inv.dtype)
    if dyn_mask is not None and dyn_weight != 1.0:
        vf = vf * (1.0 + (dyn_weight - 1.0) * (dyn_mask > 0.5).to(vf.dtype))
    n = vf.sum().clamp(min=1.0)
    per = [(torch.abs(p - gt_inv) * vf).sum() / n for p in invd_full]
    w = gamma_weights(len(per), gamma)
    total = sum(wi * li for wi, li in zip(w, per))
    return total, per


def project_normalised(depth: torch.Tensor, k: torch.Tensor, R: torch.Tensor, t: torch.Tensor):
    """Back-project depth (B, 1, H, W) with intrinsics k (B, 4), apply X' = R X + t, project.
    Returns (grid (B, H, W, 2) in [-1, 1] normalised coordinates, z (B, H, W))."""
    B, _, H, W = depth.shape
    dt, dev = depth.dtype, depth.device
    fx, fy, cx, cy = [v.to(dt).view(B, 1) for v in k.unbind(1)]
    ys, xs = torch.meshgrid(torch.arange(H, dtype=dt, device=dev),
                            torch.arange(W, dtype=dt, device=dev), indexing="ij")
    xs = xs.reshape(1, -1)
    ys = ys.reshape(1, -1)
    d = depth.view(B, H * W)
    X = torch.stack([(xs - cx) / fx * d, (ys - cy) / fy * d, d.expand(B, -1)], dim=1)  # B,3,N
    Xn = R.to(dt) @ X + t.to(dt).unsqueeze(-1)
    z_raw = Xn[:, 2]
    z = z_raw.clamp(min=1e-5)
    u = fx * Xn[:, 0] / z + cx
    v = fy * Xn[:, 1] / z + cy
    g = torch.stack([2.0 * u / (W - 1) - 1.0, 2.0 * v / (H - 1) - 1.0], dim=-1)
    return g.view(B, H, W, 2), z_raw.view(B, H, W)


def _inside(g):
    return (g.abs() <= 1.0).all(dim=-1)


def pose_view_loss(pred_pose: torch.Tensor, gt_T: torch.Tensor, gt_depth: torch.Tensor,
                   k: torch.Tensor, sample_ok: torch.Tensor, min_depth: float = 0.2,
                   max_depth: float = 20.0, max_error: float = 1.0) -> torch.Tensor:
    """pred_pose (B, 6), gt_T (B, 4, 4), gt_depth (B, 1, H, W), k (B, 4), sample_ok (B,) bool."""
    R_p, t_p = pose_to_rt(pred_pose)
    g_p, _ = project_normalised(gt_depth, k, R_p, t_p)
    g_g, z_g = project_normalised(gt_depth, k, gt_T[:, :3, :3], gt_T[:, :3, 3])
    valid = (_inside(g_p) & _inside(g_g) & (z_g > 1e-5) &
             (gt_depth[:, 0] > min_depth) & (gt_depth[:, 0] < max_depth) &
             sample_ok.view(-1, 1, 1))
    vf = valid.to(gt_depth.dtype).unsqueeze(-1)
    diff = torch.abs(g_p - g_g).clamp(max=max_error)
    return (diff * vf).sum() / (2.0 * vf.sum()).clamp(min=1.0)


def pose_loss(poses: Sequence[Dict[int, torch.Tensor]], gt_poses: torch.Tensor,
              offsets: Sequence[int], has_pose: torch.Tensor, gt_depth: torch.Tensor,
              k: torch.Tensor, min_depth: float = 0.2, max_depth: float = 20.0,
              gamma: float = GAMMA) -> Tuple[torch.Tensor, List[torch.Tensor]]:
    """poses: [dict offset -> (B, 6)] per output (init, stage 1..m); gt_poses (B, F-1, 4, 4) in the
    order of ``offsets`` (the non-zero frame offsets); has_pose (B,) bool.
    Returns (weighted total, per-output losses). When no sample has a GT pose the loss is 0 but
    stays connected to the graph (DistributedDataParallel needs every parameter's gradient)."""
    has_pose = has_pose.to(torch.bool)
    per = []
    for out in poses:
        if not bool(has_pose.any()):
            per.append(sum(p.sum() for p in out.values()) * 0.0)
            continue
        views = [pose_view_loss(p, gt_poses[:, offsets.index(o)], gt_depth, k, has_pose,
                                min_depth, max_depth) for o, p in sorted(out.items())]
        per.append(sum(views) / len(views))
    w = gamma_weights(len(per), gamma)
    total = sum(wi * li for wi, li in zip(w, per))
    return total, per


# --------------------------------------------------------------------------- evaluation
def abs_rel(pred_depth: torch.Tensor, gt_depth: torch.Tensor, valid: torch.Tensor,
            median_scale: bool, scale_valid: torch.Tensor = None, min_depth: float = 0.2,
            max_depth: float = 80.0):
    """AbsRel of one image over ``valid`` pixels, DRO protocol: the prediction is clamped
    >= 1e-6; with median_scale it is multiplied by median(g / p) over ``scale_valid`` (default
    ``valid``; for the dynamic-pixel metric the scale comes from all valid pixels of the image);
    then clamped to [min_depth, max_depth]. Returns (value, n) or (nan, 0) without valid pixels."""
    if scale_valid is None:
        scale_valid = valid
    g = gt_depth[valid]
    if g.numel() == 0:
        return float("nan"), 0
    p = pred_depth[valid].clamp(min=1e-6)
    if median_scale:
        gs = gt_depth[scale_valid]
        ps = pred_depth[scale_valid].clamp(min=1e-6)
        p = p * torch.median(gs / ps)
    p = p.clamp(min_depth, max_depth)
    return float((torch.abs(g - p) / g).mean()), int(g.numel())


def batch_abs_rel(invd_full: torch.Tensor, gt_depth: torch.Tensor, dyn_mask: torch.Tensor,
                  min_depth: float = 0.2, max_depth: float = 80.0) -> Dict[str, List[float]]:
    """Per-image AbsRel of one prediction (B, 1, H, W inverse depth at the GT size) over valid
    GT pixels (min_depth < g < max_depth) and over valid dynamic pixels; median-scaled ('med')
    and not ('raw'). Images without dynamic pixels give nan for the dynamic entries."""
    from .geometry import inv2depth
    pred = inv2depth(invd_full)
    out = {"all_med": [], "all_raw": [], "dyn_med": [], "dyn_raw": []}
    for b in range(pred.shape[0]):
        g = gt_depth[b, 0]
        p = pred[b, 0]
        valid = (g > min_depth) & (g < max_depth)
        dyn = valid & (dyn_mask[b, 0] > 0.5)
        out["all_med"].append(abs_rel(p, g, valid, True, None, min_depth, max_depth)[0])
        out["all_raw"].append(abs_rel(p, g, valid, False, None, min_depth, max_depth)[0])
        out["dyn_med"].append(abs_rel(p, g, dyn, True, valid, min_depth, max_depth)[0])
        out["dyn_raw"].append(abs_rel(p, g, dyn, False, None, min_depth, max_depth)[0])
    return out
