import os
import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from ctadepth_ref.config import ModelConfig
from ctadepth_ref.data import (KittiDataset, SimDataset, frame_offsets, make_dataset,
                               read_sim_poses, resize_nearest)
from ctadepth_ref.losses import project_normalised
from fake_sim import write_fake_sim

CFG = ModelConfig.tiny()


def test_sim_sample_layout(fake_sim_tiny):
    ds = make_dataset(fake_sim_tiny, "train", CFG)
    assert isinstance(ds, SimDataset) and len(ds) == 2 * 6
    s = ds[3]
    F_ = len(frame_offsets(CFG))
    assert frame_offsets(CFG) == [0, -2, -1, 1]
    assert s["images"].shape == (F_, 3, 96, 288) and s["images"].dtype == torch.float32
    assert 0 <= float(s["images"].min()) and float(s["images"].max()) <= 1
    assert s["depth"].shape == (1, 96, 288) and s["mask"].shape == (1, 96, 288)
    assert s["poses"].shape == (F_ - 1, 4, 4)
    assert bool(s["has_pose"]) and bool(s["has_mask"]) and not bool(s["flipped"])
    seq, ref = s["seq"], s["index"]
    calib = [float(x) for x in open(os.path.join(fake_sim_tiny, seq, "calib.txt")).read().split()]
    assert s["intrinsics"].tolist() == pytest.approx(calib)
    T = read_sim_poses(os.path.join(fake_sim_tiny, seq, "poses.txt"))
    for j, o in enumerate(frame_offsets(CFG)[1:]):
        expect = np.linalg.inv(T[ref + o]) @ T[ref]
        assert np.allclose(s["poses"][j].numpy(), expect, atol=1e-5)
    # the reference image is the stored PNG
    png = np.asarray(Image.open(os.path.join(fake_sim_tiny, seq, "image", f"{ref:06d}.png")))
    assert np.allclose(s["images"][0].numpy().transpose(1, 2, 0), png / 255.0)
    d = np.asarray(Image.open(os.path.join(fake_sim_tiny, seq, "depth", f"{ref:06d}.png")))
    assert np.allclose(s["depth"][0].numpy(), d / 256.0)


def _warp_errors(s, offsets):
    """Mean |warp(I_n -> ref) - I_r| with GT depth + GT pose, and without warping, on static
    pixels inside the neighbour."""
    img, d, k = s["images"], s["depth"][None], s["intrinsics"][None]
    res = []
    for j, _ in enumerate(offsets[1:]):
        T = s["poses"][j][None]
        g, _ = project_normalised(d, k, T[:, :3, :3], T[:, :3, 3])
        w = F.grid_sample(img[j + 1][None], g, align_corners=True)[0]
        ok = (g[0].abs() <= 1).all(-1) & (d[0, 0] > 0) & (s["mask"][0] < 0.5)
        res.append((float((w - img[0]).abs().mean(0)[ok].mean()),
                    float((img[j + 1] - img[0]).abs().mean(0)[ok].mean())))
    return res


def test_gt_geometry_warps_consistently(fake_sim_tiny):
    """GT depth + T_nr warp the neighbours onto the reference (the pose convention of spec 5.5)."""
    ds = make_dataset(fake_sim_tiny, "train", CFG)
    for idx in (0, 7):
        for warp_err, id_err in _warp_errors(ds[idx], frame_offsets(CFG)):
            assert warp_err < 0.3 * id_err


def test_flip_consistency(fake_sim_tiny):
    ds = SimDataset(fake_sim_tiny, "train", CFG, augment=True, seed=0)
    plain = SimDataset(fake_sim_tiny, "train", CFG, augment=False)
    n_flipped = 0
    for idx in range(len(ds)):
        s = ds[idx]
        if not bool(s["flipped"]):
            continue
        n_flipped += 1
        p = plain[idx]
        # depth / mask mirrored, cx -> W - 1 - cx, T -> F T F
        assert torch.equal(s["depth"], torch.flip(p["depth"], dims=[-1]))
        assert torch.equal(s["mask"], torch.flip(p["mask"], dims=[-1]))
        k, kp = s["intrinsics"], p["intrinsics"]
        assert float(k[2]) == pytest.approx(CFG.width - 1 - float(kp[2]))
        Fm = torch.diag(torch.tensor([-1.0, 1, 1, 1]))
        assert torch.allclose(s["poses"], Fm @ p["poses"] @ Fm)
        # t_x, and the (r_y, r_z)-carrying entries change sign
        assert torch.allclose(s["poses"][:, 0, 3], -p["poses"][:, 0, 3])
        # geometry stays consistent after the flip...
        for warp_err, id_err in _warp_errors(s, frame_offsets(CFG)):
            assert warp_err < 0.3 * id_err
        # ...and would not with the poses left unflipped
        bad = dict(s)
        bad["poses"] = p["poses"]
        errs_bad = _warp_errors(bad, frame_offsets(CFG))
        errs_good = _warp_errors(s, frame_offsets(CFG))
        assert sum(e for e, _ in errs_bad) > 1.5 * sum(e for e, _ in errs_good)
        if n_flipped >= 2:
            break
    assert n_flipped >= 1


def test_augmentation_deterministic(fake_sim_tiny):
    a = SimDataset(fake_sim_tiny, "train", CFG, augment=True, seed=5)
    b = SimDataset(fake_sim_tiny, "train", CFG, augment=True, seed=5)
    a.set_epoch(3)
    b.set_epoch(3)
    assert torch.equal(a[4]["images"], b[4]["images"])
    b.set_epoch(4)
    assert not torch.equal(a[4]["images"], b[4]["images"])


def test_resize_to_network_size(tmp_path):
    root = write_fake_sim(str(tmp_path / "big"), seqs=4, frames=6, height=192, width=576, seed=3)
    ds = SimDataset(root, "train", CFG)
    s = ds[0]
    seq, ref = s["seq"], s["index"]
    calib = [float(x) for x in open(os.path.join(root, seq, "calib.txt")).read().split()]
    assert s["intrinsics"].tolist() == pytest.approx([calib[0] / 2, calib[1] / 2,
                                                      calib[2] / 2, calib[3] / 2])
    d = np.asarray(Image.open(os.path.join(root, seq, "depth", f"{ref:06d}.png"))) / 256.0
    assert np.allclose(s["depth"][0].numpy(), d[1::2, 1::2])  # nearest
    assert np.allclose(resize_nearest(d, (96, 288)), d[1::2, 1::2])
    im = Image.open(os.path.join(root, seq, "image", f"{ref:06d}.png")).convert("RGB")
    lz = np.asarray(im.resize((288, 96), Image.LANCZOS)) / 255.0
    assert np.allclose(s["images"][0].numpy().transpose(1, 2, 0), lz, atol=1e-6)


def _make_kitti(src_sim, root):
    """KITTI raw layout from a fake sim sequence: GT only for frames 1..7 of 10."""
    date = "2011_09_26"
    drive = f"{date}/{date}_drive_0001_sync"
    seq = os.path.join(src_sim, "seq_0000")
    fx, fy, cx, cy = [float(x) for x in open(os.path.join(seq, "calib.txt")).read().split()]
    os.makedirs(os.path.join(root, drive, "image_02", "data"))
    os.makedirs(os.path.join(root, drive, "proj_depth", "groundtruth", "image_02"))
    with open(os.path.join(root, date, "calib_cam_to_cam.txt"), "w") as f:
        f.write("calib_time: 09-Jan-2012 13:57:47\n")
        f.write("P_rect_01: 1 0 0 0 0 1 0 0 0 0 1 0\n")
        f.write(f"P_rect_02: {fx} 0 {cx} 44.85 0 {fy} {cy} 0.2163 0 0 1 0.0027\n")
    for i in range(10):
        shutil.copy(os.path.join(seq, "image", f"{i:06d}.png"),
                    os.path.join(root, drive, "image_02", "data", f"{i:010d}.png"))
        if 1 <= i <= 7:
            shutil.copy(os.path.join(seq, "depth", f"{i:06d}.png"),
                        os.path.join(root, drive, "proj_depth", "groundtruth", "image_02",
                                     f"{i:010d}.png"))
    split = os.path.join(root, "eigen.txt")
    with open(split, "w") as f:
        for i in (1, 2, 4, 7, 8):
            f.write(f"{drive} {i:010d} l\n")
    return split, (fx, fy, cx, cy)


def test_kitti_layout(fake_sim_tiny, tmp_path):
    root = str(tmp_path / "kitti")
    split, k = _make_kitti(fake_sim_tiny, root)
    ds = make_dataset(root, "train", CFG, split_file=split)
    assert isinstance(ds, KittiDataset)
    # 1: no frame -1-2; 8: frame 9 ok but no GT; 2, 4, 7 kept (neighbours -2..+1 exist)
    assert [r for _, r in ds.samples] == [2, 4, 7] and ds.dropped == 2
    s = ds[1]
    assert not bool(s["has_pose"]) and not bool(s["has_mask"])
    assert s["intrinsics"].tolist() == pytest.approx(list(k))
    assert torch.equal(s["poses"], torch.eye(4).repeat(3, 1, 1))
    assert float(s["mask"].sum()) == 0.0
    d = np.asarray(Image.open(os.path.join(fake_sim_tiny, "seq_0000", "depth", "000004.png")))
    assert np.allclose(s["depth"][0].numpy(), d / 256.0)
    # the loader collates
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["images"].shape == (2, 4, 3, 96, 288)


def test_depth_byteswap_detection(fake_sim_tiny, tmp_path):
    ok = SimDataset(fake_sim_tiny, "train", CFG)
    assert ok.depth_byteswap is False
    root = write_fake_sim(str(tmp_path / "swapped"), seqs=4, frames=10, height=96, width=288,
                          seed=1, byteswap_depth=True)
    sw = SimDataset(root, "train", CFG)
    assert sw.depth_byteswap is True
    assert torch.equal(sw[3]["depth"], ok[3]["depth"])
    forced = SimDataset(root, "train", CFG, depth_byteswap=False)
    assert not torch.equal(forced[3]["depth"], ok[3]["depth"])
