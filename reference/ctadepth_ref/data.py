"""Training / evaluation data (docs/dataset.md): the ctadepth-sim layout and the KITTI raw layout.

A sample (dict of tensors, default-collatable):

  images      (F, 3, H, W) float32 in [0, 1] at the network input size, frame order
              ``[0] + cfg.all_offsets()`` (see ``frame_offsets``); resized with PIL Lanczos when
              the stored size differs
  intrinsics  (4,) [fx, fy, cx, cy] at the network input size (plain ratios, spec 1.A)
  depth       (1, H, W) metric GT depth of the reference frame, 0 = no depth; at the network
              size (stored size when equal; nearest-neighbour resized otherwise)
  mask        (1, H, W) 1 on dynamic-object pixels (nearest resized); zeros when unknown
  has_mask    () bool
  poses       (F-1, 4, 4) GT relative poses T_nr = inv(T_wc[n]) @ T_wc[r] for the non-zero
              offsets in order (maps reference-camera points into the neighbour camera);
              identity when unknown
  has_pose    () bool (False for KITTI: the pose loss is then off for the sample)
  flipped     () bool (augmentation)
  seq, index  sequence name and reference frame index

Depth PNGs: the PNG standard stores 16-bit samples big-endian (what PIL decodes). The first
ctadepth-sim datasets were written with the bytes swapped; ``SimDataset(depth_byteswap="auto")``
detects this once per dataset from a few depth maps (``detect_depth_byteswap``) and swaps back.

Augmentation (train only, ``augment=True``) is deterministic per (seed, epoch, sample index), so
that ``--resume`` reproduces a run exactly whatever the number of loader workers:
  * photometric: brightness / contrast / saturation factors shared by all frames of the sample,
    plus a mild per-frame gain, then clamp to [0, 1];
  * horizontal flip (p = 0.5) of ALL frames, GT depth and mask together, with cx -> (W - 1) - cx
    (pixel centres at integer coordinates 0..W-1, the convention of the network's geometry, spec
    5.5) and every pose T -> F T F, F = diag(-1, 1, 1, 1) (t_x, r_y, r_z change sign).
"""
from __future__ import annotations

import json
import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from .config import ModelConfig

FLIP = np.diag([-1.0, 1.0, 1.0, 1.0])


def frame_offsets(cfg: ModelConfig) -> List[int]:
    """Frame order of ``images``: reference first, then the sorted non-zero offsets."""
    return [0] + cfg.all_offsets()


# --------------------------------------------------------------------------- file readers
def read_rgb(path: str) -> Image.Image:
    with Image.open(path) as im:
        return im.convert("RGB")


def image_to_array(im: Image.Image, size_hw: Tuple[int, int]) -> np.ndarray:
    """PIL RGB -> float32 (3, H, W) in [0, 1], Lanczos-resized to size_hw if it differs."""
    H, W = size_hw
    if (im.height, im.width) != (H, W):
        im = im.resize((W, H), Image.LANCZOS)
    a = np.asarray(im, dtype=np.float32) / 255.0
    return np.ascontiguousarray(a.transpose(2, 0, 1))


def read_depth_raw(path: str) -> np.ndarray:
    """16-bit PNG samples as uint16 (PNG byte order, big-endian, as PIL decodes it)."""
    with Image.open(path) as im:
        a = np.array(im)
    return a.astype(np.uint16)


def read_depth_png(path: str, byteswap: bool = False) -> np.ndarray:
    """16-bit PNG, metric depth * 256, 0 = no depth -> float32 metres (H, W).
    ``byteswap`` reads files whose 16-bit samples were written little-endian (a writer bug:
    the PNG standard is big-endian)."""
    a = read_depth_raw(path)
    if byteswap:
        a = a.byteswap()
    return a.astype(np.float32) / 256.0


def _roughness(a: np.ndarray) -> float:
    a = a.astype(np.float64)
    ok = (a[:, 1:] > 0) & (a[:, :-1] > 0)
    return float(np.abs(np.diff(a, axis=1))[ok].mean()) if ok.any() else 0.0


def detect_depth_byteswap(paths: Sequence[str]) -> bool:
    """True when the 16-bit depth PNGs look byte-swapped: a depth map is piecewise smooth, so
    the byte order under which neighbouring pixels differ much less is the right one (with
    swapped bytes the low byte's noise lands in the high byte: a ~20x rougher map)."""
    raw = sw = 0.0
    for p in paths:
        a = read_depth_raw(p)
        raw += _roughness(a)
        sw += _roughness(a.byteswap())
    return sw * 3.0 < raw


def read_mask_png(path: str) -> np.ndarray:
    with Image.open(path) as im:
        a = np.array(im.convert("L"))
    return (a > 127).astype(np.float32)


def resize_nearest(a: np.ndarray, size_hw: Tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a 2-D map (source index floor((i + 0.5) * in / out))."""
    H, W = size_hw
    h0, w0 = a.shape
    if (h0, w0) == (H, W):
        return a
    ys = np.minimum(((np.arange(H) + 0.5) * h0 / H).astype(np.int64), h0 - 1)
    xs = np.minimum(((np.arange(W) + 0.5) * w0 / W).astype(np.int64), w0 - 1)
    return a[ys][:, xs]


def scale_intrinsics(k: Sequence[float], src_hw: Tuple[int, int], dst_hw: Tuple[int, int]):
    """Plain ratios (spec 1.A): fx, cx * W/W0; fy, cy * H/H0."""
    sy = dst_hw[0] / src_hw[0]
    sx = dst_hw[1] / src_hw[1]
    fx, fy, cx, cy = k
    return [fx * sx, fy * sy, cx * sx, cy * sy]


def read_sim_calib(path: str) -> List[float]:
    with open(path) as f:
        vals = [float(x) for x in f.read().split()]
    if len(vals) != 4:
        raise ValueError(f"{path}: expected 'fx fy cx cy', got {len(vals)} numbers")
    return vals


def read_sim_poses(path: str) -> np.ndarray:
    """poses.txt -> (N, 4, 4) float64 camera-to-world T_wc."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.strip():
                v = [float(x) for x in line.split()]
                if len(v) != 12:
                    raise ValueError(f"{path}: pose line with {len(v)} numbers")
                rows.append(v)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    return T


def relative_pose(T_wc_r: np.ndarray, T_wc_n: np.ndarray) -> np.ndarray:
    """T_nr = inv(T_wc[n]) @ T_wc[r]: reference-camera points -> neighbour camera."""
    return np.linalg.inv(T_wc_n) @ T_wc_r


def read_kitti_p_rect_02(path: str) -> List[float]:
    """calib_cam_to_cam.txt -> [fx, fy, cx, cy] of P_rect_02."""
    with open(path) as f:
        for line in f:
            if line.startswith("P_rect_02:"):
                v = [float(x) for x in line.split(":", 1)[1].split()]
                P = np.asarray(v).reshape(3, 4)
                return [P[0, 0], P[1, 1], P[0, 2], P[1, 2]]
    raise ValueError(f"{path}: no P_rect_02 line")


def read_split(path: str) -> List[Tuple[str, int]]:
    out = []
    with open(path) as f:
        for line in f:
            p = line.split()
            if len(p) >= 2:
                out.append((p[0], int(p[1])))
    return out


# --------------------------------------------------------------------------- augmentation
def flip_sample(images: np.ndarray, depth: np.ndarray, mask: np.ndarray, k: List[float],
                poses: np.ndarray, width: int):
    """Horizontal flip of every frame + GT, intrinsics and poses (x -> -x)."""
    images = images[..., ::-1].copy()
    depth = depth[..., ::-1].copy()
    mask = mask[..., ::-1].copy()
    fx, fy, cx, cy = k
    k = [fx, fy, (width - 1) - cx, cy]
    poses = FLIP @ poses @ FLIP
    return images, depth, mask, k, poses


def photometric(images: np.ndarray, rng: np.random.Generator, strength: float = 0.2,
                per_frame: float = 0.03) -> np.ndarray:
    """Brightness / contrast / saturation shared by all frames + mild per-frame gain."""
    b = rng.uniform(1 - strength, 1 + strength)
    c = rng.uniform(1 - strength, 1 + strength)
    s = rng.uniform(1 - strength, 1 + strength)
    out = images * b
    mean = out.mean(axis=(1, 2, 3), keepdims=True)
    out = (out - mean) * c + mean
    grey = out.mean(axis=1, keepdims=True)
    out = (out - grey) * s + grey
    gains = rng.uniform(1 - per_frame, 1 + per_frame, size=(images.shape[0], 1, 1, 1))
    return np.clip(out * gains, 0.0, 1.0).astype(np.float32)


# --------------------------------------------------------------------------- datasets
class _Base(Dataset):
    def __init__(self, cfg: ModelConfig, augment: bool = False, seed: int = 0,
                 flip: bool = True):
        self.cfg = cfg
        self.offsets = frame_offsets(cfg)
        self.size_hw = (cfg.height, cfg.width)
        self.augment = augment
        self.flip = flip
        self.seed = seed
        self.epoch = 0
        self.samples: List[Tuple[str, int]] = []

    def set_epoch(self, epoch: int):
        self.epoch = int(epoch)

    def __len__(self):
        return len(self.samples)

    def _finish(self, idx, seq, ref, images, depth, mask, has_mask, k, poses, has_pose):
        flipped = False
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, idx])
            images = photometric(images, rng)
            if self.flip and rng.uniform() < 0.5:
                images, depth, mask, k, poses = flip_sample(images, depth, mask, k, poses,
                                                            self.size_hw[1])
                flipped = True
        return {
            "images": torch.from_numpy(np.ascontiguousarray(images, dtype=np.float32)),
            "intrinsics": torch.tensor(k, dtype=torch.float32),
            "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None],
            "mask": torch.from_numpy(np.ascontiguousarray(mask, dtype=np.float32))[None],
            "has_mask": torch.tensor(has_mask),
            "poses": torch.from_numpy(np.ascontiguousarray(poses, dtype=np.float32)),
            "has_pose": torch.tensor(has_pose),
            "flipped": torch.tensor(flipped),
            "seq": seq,
            "index": ref,
        }


class SimDataset(_Base):
    """ctadepth-sim layout (docs/dataset.md): DIR/splits/<split>.txt lines '<seq> <frame>'."""

    def __init__(self, root: str, split: str, cfg: ModelConfig, augment: bool = False,
                 seed: int = 0, flip: bool = True, split_file: Optional[str] = None,
                 max_samples: Optional[int] = None, depth_byteswap="auto"):
        super().__init__(cfg, augment, seed, flip)
        self.root = root
        path = split_file or os.path.join(root, "splits", f"{split}.txt")
        samples = read_split(path)
        # The splits list the references that have the writer's neighbours; a configuration with
        # offsets beyond them (a causal one reading -3, say) keeps the references that have its own.
        samples = [(q, r) for q, r in samples if all(
            os.path.exists(os.path.join(root, q, "image", f"{r + o:06d}.png")) for o in self.offsets)]
        if max_samples is not None and len(samples) > max_samples:
            # evenly spread deterministic subset
            sel = np.linspace(0, len(samples) - 1, max_samples).round().astype(int)
            samples = [samples[i] for i in sel]
        self.samples = samples
        self._calib: Dict[str, List[float]] = {}
        self._poses: Dict[str, np.ndarray] = {}
        meta = os.path.join(root, "dataset.json")
        self.meta = json.load(open(meta)) if os.path.exists(meta) else {}
        if depth_byteswap == "auto":
            probe = [os.path.join(root, q, "depth", f"{r:06d}.png")
                     for q, r in samples[:: max(1, len(samples) // 4)][:4]]
            depth_byteswap = detect_depth_byteswap(probe) if probe else False
        self.depth_byteswap = bool(depth_byteswap)

    def _seq(self, seq):
        if seq not in self._calib:
            self._calib[seq] = read_sim_calib(os.path.join(self.root, seq, "calib.txt"))
            self._poses[seq] = read_sim_poses(os.path.join(self.root, seq, "poses.txt"))
        return self._calib[seq], self._poses[seq]

    def __getitem__(self, idx):
        seq, ref = self.samples[idx]
        calib, T_wc = self._seq(seq)
        d = os.path.join(self.root, seq)
        ims = []
        src_hw = None
        for o in self.offsets:
            im = read_rgb(os.path.join(d, "image", f"{ref + o:06d}.png"))
            if src_hw is None:
                src_hw = (im.height, im.width)
            ims.append(image_to_array(im, self.size_hw))
        images = np.stack(ims)
        k = scale_intrinsics(calib, src_hw, self.size_hw)
        depth = resize_nearest(read_depth_png(os.path.join(d, "depth", f"{ref:06d}.png"),
                                              self.depth_byteswap), self.size_hw)
        mpath = os.path.join(d, "mask", f"{ref:06d}.png")
        has_mask = os.path.exists(mpath)
        mask = (resize_nearest(read_mask_png(mpath), self.size_hw) if has_mask
                else np.zeros(self.size_hw, np.float32))
        poses = np.stack([relative_pose(T_wc[ref], T_wc[ref + o]) for o in self.offsets[1:]])
        return self._finish(idx, seq, ref, images, depth, mask, has_mask, k, poses, True)


class KittiDataset(_Base):
    """KITTI raw + improved GT (docs/dataset.md): Eigen split lines
    '2011_09_26/2011_09_26_drive_0002_sync 0000000069 l'. Lines whose neighbour frames or GT are
    missing are dropped. No GT pose (pose loss off), no dynamic mask."""

    def __init__(self, root: str, split_file: str, cfg: ModelConfig, augment: bool = False,
                 seed: int = 0, flip: bool = True, max_samples: Optional[int] = None):
        super().__init__(cfg, augment, seed, flip)
        self.root = root
        kept, dropped = [], 0
        for drive, ref in read_split(split_file):
            ok = os.path.exists(self._gt_path(drive, ref)) and all(
                os.path.exists(self._img_path(drive, ref + o)) for o in self.offsets)
            if ok:
                kept.append((drive, ref))
            else:
                dropped += 1
        if max_samples is not None and len(kept) > max_samples:
            sel = np.linspace(0, len(kept) - 1, max_samples).round().astype(int)
            kept = [kept[i] for i in sel]
        self.samples = kept
        self.dropped = dropped
        self._calib: Dict[str, List[float]] = {}

    def _img_path(self, drive, i):
        return os.path.join(self.root, drive, "image_02", "data", f"{i:010d}.png")

    def _gt_path(self, drive, i):
        return os.path.join(self.root, drive, "proj_depth", "groundtruth", "image_02",
                            f"{i:010d}.png")

    def __getitem__(self, idx):
        drive, ref = self.samples[idx]
        date = drive.split("/")[0]
        if date not in self._calib:
            self._calib[date] = read_kitti_p_rect_02(
                os.path.join(self.root, date, "calib_cam_to_cam.txt"))
        ims, src_hw = [], None
        for o in self.offsets:
            im = read_rgb(self._img_path(drive, ref + o))
            if src_hw is None:
                src_hw = (im.height, im.width)
            ims.append(image_to_array(im, self.size_hw))
        images = np.stack(ims)
        k = scale_intrinsics(self._calib[date], src_hw, self.size_hw)
        depth = resize_nearest(read_depth_png(self._gt_path(drive, ref)), self.size_hw)
        mask = np.zeros(self.size_hw, np.float32)
        poses = np.tile(np.eye(4), (len(self.offsets) - 1, 1, 1))
        return self._finish(idx, drive, ref, images, depth, mask, False, k, poses, False)


def make_dataset(data: str, split: str, cfg: ModelConfig, augment: bool = False, seed: int = 0,
                 flip: bool = True, split_file: Optional[str] = None,
                 max_samples: Optional[int] = None, depth_byteswap="auto"):
    """Sim layout when DIR/splits/ exists (or DIR/dataset.json), else KITTI raw (needs
    split_file). depth_byteswap (sim only): "auto" (detect), True or False."""
    if os.path.isdir(os.path.join(data, "splits")) or os.path.exists(
            os.path.join(data, "dataset.json")):
        return SimDataset(data, split, cfg, augment, seed, flip, split_file, max_samples,
                          depth_byteswap)
    if split_file is None:
        raise ValueError(f"{data}: not a sim dataset (no splits/) and no KITTI split file given")
    return KittiDataset(data, split_file, cfg, augment, seed, flip, max_samples)


def batch_frames(batch: dict, cfg: ModelConfig) -> Dict[int, torch.Tensor]:
    """Collated batch -> {offset: (B, 3, H, W)} for forward_train."""
    return {o: batch["images"][:, i] for i, o in enumerate(frame_offsets(cfg))}
