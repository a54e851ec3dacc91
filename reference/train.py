#!/usr/bin/env python3
"""Supervised training of CTA-Depth (spec section 2 "Training [DRO]").

    python reference/train.py --data DIR --preset tiny --out RUN_DIR [--epochs E]
        [--max-minutes M] [--batch 4] [--lr 2e-4] [--step-epochs 30 --gamma-lr 0.5]
        [--workers N] [--resume] [--seed S] [--threads T] [--val-every K]

Also runs unchanged under ``torchrun --nproc_per_node=N`` (DistributedDataParallel, gloo on CPU,
nccl on CUDA; DistributedSampler; rank 0 writes logs and checkpoints).

Data: docs/dataset.md (sim layout, or KITTI raw with --split/--val-split Eigen files; KITTI
has no GT pose, the pose loss is then off). Losses: ctadepth_ref/losses.py. The learning rate
follows StepLR on optimiser steps: it is multiplied by --gamma-lr every
round(--step-epochs * steps_per_epoch) steps (fractional --step-epochs allowed, so that short
runs can scale the paper's 30-of-100-epochs schedule).

RUN_DIR gets: last.pt (model, optimiser, scheduler, epoch, step, position in the epoch, RNG
states, wall time; written at each epoch end, every --ckpt-minutes inside an epoch and when
stopping early), train_log.csv (one row per
step), val_log.csv (one row per validation), final.safetensors (f32) and final-f16.safetensors
(docs/checkpoint.md, via checkpoint.save_checkpoint), rank<r>_state.txt (sha256 + sum of each
rank's final state_dict; the DDP test compares them), args.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.distributed as dist  # noqa: E402
from torch.nn.parallel import DistributedDataParallel as DDP  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402
from torch.utils.data.distributed import DistributedSampler  # noqa: E402

from ctadepth_ref.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from ctadepth_ref.data import batch_frames, frame_offsets, make_dataset  # noqa: E402
from ctadepth_ref.losses import GAMMA, batch_abs_rel, depth_loss, pose_loss  # noqa: E402
from ctadepth_ref.train_utils import (CsvLog, SkipSampler, TrainWrapper, build_config,  # noqa
                                      rng_state, set_rng_state, state_hash, state_sum,
                                      train_init)


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="dataset root (docs/dataset.md)")
    ap.add_argument("--preset", default="tiny", choices=["tiny", "paper"])
    ap.add_argument("--config-json", default=None,
                    help="JSON file or string: config fields overriding the preset")
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="stop (checkpoint + export) after this much wall time")
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    ap.add_argument("--batch", type=int, default=4, help="batch size per process")
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--lr-override", type=float, default=None,
                    help="with --resume: set the learning rate to this value (StepLR then keeps "
                         "decaying it from there)")
    ap.add_argument("--step-epochs", type=float, default=30.0,
                    help="StepLR period in epochs (fractional allowed; applied per step)")
    ap.add_argument("--gamma-lr", type=float, default=0.5)
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--clip", type=float, default=1.0, help="grad-norm clip (0 = off)")
    ap.add_argument("--pose-weight", type=float, default=1.0)
    ap.add_argument("--dyn-weight", type=float, default=1.0,
                    help="weight of dynamic-mask pixels in the training depth loss (1 = spec; "
                         "validation always uses 1)")
    ap.add_argument("--min-depth", type=float, default=0.2)
    ap.add_argument("--max-depth", type=float, default=80.0)
    ap.add_argument("--pose-max-depth", type=float, default=None,
                    help="GT depth limit of the pose loss (default max-depth / 4)")
    ap.add_argument("--depth-byteswap", default="auto", choices=["auto", "yes", "no"],
                    help="sim depth PNGs written little-endian (auto: detect)")
    ap.add_argument("--no-flip", action="store_true", help="no horizontal-flip augmentation")
    ap.add_argument("--no-augment", action="store_true", help="no augmentation at all")
    ap.add_argument("--split", default=None, help="train split file (KITTI: Eigen lines)")
    ap.add_argument("--val-split", default=None, help="val split file (KITTI: Eigen lines)")
    ap.add_argument("--val-max", type=int, default=None,
                    help="use an evenly spread subset of this many val samples")
    ap.add_argument("--val-every", type=int, default=1, help="validate every K epochs")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    ap.add_argument("--init-weights", default=None,
                    help="start a new run (not --resume) from this safetensors checkpoint's weights; "
                         "its tensors must have this run's shapes (offsets or image size may differ)")
    ap.add_argument("--stage-gamma", type=float, default=GAMMA,
                    help="loss weight decay over the outputs: w_k = gamma^(m-k), normalised "
                         "(default the spec's 0.85; 1.0 weighs the initial prediction and every stage alike)")
    ap.add_argument("--iter-loss", action="store_true",
                    help="RAFT-style sequence loss: the depth loss on every refinement iteration's "
                         "convex-upsampled output (and the initial one), weighted w_k = "
                         "--iter-gamma^(n-1-k) normalised, instead of on the stage outputs only "
                         "(the pose loss stays per stage)")
    ap.add_argument("--iter-gamma", type=float, default=0.8,
                    help="weight decay over the iterations for --iter-loss (RAFT's 0.8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads per process (default: cores / local processes)")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0,
                    help="also write last.pt inside an epoch every this many minutes")
    ap.add_argument("--log-every", type=int, default=1, help="train_log.csv row every K steps")
    return ap.parse_args(argv)


# --------------------------------------------------------------------------- distributed
class Dist:
    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(self.world)))
        self.on = self.world > 1
        self.cuda = torch.cuda.is_available()
        if self.cuda:
            torch.cuda.set_device(self.local_rank)
            self.device = torch.device("cuda", self.local_rank)
        else:
            self.device = torch.device("cpu")
        if self.on:
            dist.init_process_group(backend="nccl" if self.cuda else "gloo")

    @property
    def main(self):
        return self.rank == 0

    def all_sum(self, t: torch.Tensor) -> torch.Tensor:
        if self.on:
            t = t.clone()
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def barrier(self):
        if self.on:
            dist.barrier()

    def broadcast_buffers(self, model):
        """BatchNorm running statistics: rank 0's everywhere (what DDP broadcasts per forward)."""
        if self.on:
            for b in model.buffers():
                dist.broadcast(b.data, 0)

    def close(self):
        if self.on:
            dist.destroy_process_group()


# --------------------------------------------------------------------------- helpers
def to_device(batch, device):
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v)
            for k, v in batch.items()}


def compute_losses(out, batch, cfg, args, dyn_weight=1.0):
    offs = frame_offsets(cfg)[1:]
    ld, ld_per = depth_loss(out["invd_full"], batch["depth"], args.min_depth, args.max_depth,
                            gamma=args.stage_gamma, dyn_mask=batch["mask"], dyn_weight=dyn_weight)
    if "invd_iter_full" in out:
        # The per-stage terms stay in the log (ld_per); the optimised depth loss is the sequence's.
        ld, _ = depth_loss(out["invd_iter_full"], batch["depth"], args.min_depth, args.max_depth,
                           gamma=args.iter_gamma, dyn_mask=batch["mask"], dyn_weight=dyn_weight)
    pmax = args.pose_max_depth if args.pose_max_depth is not None else args.max_depth / 4.0
    lp, lp_per = pose_loss(out["poses"], batch["poses"], offs, batch["has_pose"], batch["depth"],
                           batch["intrinsics"], args.min_depth, pmax, gamma=args.stage_gamma)
    return ld + args.pose_weight * lp, ld, ld_per, lp, lp_per


def loss_fields(m):
    names = ["init"] + [f"s{s}" for s in range(1, m + 1)]
    return ([f"depth_{n}" for n in names], [f"pose_{n}" for n in names])


def validate(model, loader, cfg, args, D):
    """Mean val losses (per batch, weighted by batch size) + mean per-image AbsRel of the initial
    and final prediction (median-scaled). Every rank runs its shard; sums are all-reduced."""
    model.eval()
    m = cfg.stages
    acc = torch.zeros(4 + 2 * (m + 1) + 4, dtype=torch.float64)
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, D.device)
            out = TrainWrapper(model)(batch_frames(batch, cfg), batch["intrinsics"])
            loss, ld, ld_per, lp, lp_per = compute_losses(out, batch, cfg, args)
            B = batch["depth"].shape[0]
            vals = [loss, ld, lp] + ld_per + lp_per
            acc[0] += B
            for i, v in enumerate(vals):
                acc[1 + i] += B * float(v)
            a0 = batch_abs_rel(out["invd_full"][0], batch["depth"], batch["mask"],
                               args.min_depth, args.max_depth)["all_med"]
            a1 = batch_abs_rel(out["invd_full"][-1], batch["depth"], batch["mask"],
                               args.min_depth, args.max_depth)["all_med"]
            j = 1 + len(vals)
            acc[j] += sum(x for x in a0 if not math.isnan(x))
            acc[j + 1] += sum(x for x in a1 if not math.isnan(x))
            acc[j + 2] += sum(1 for x in a0 if not math.isnan(x))
    acc = D.all_sum(acc.to(D.device)).cpu()
    n = max(acc[0].item(), 1.0)
    dn, pn = loss_fields(m)
    keys = ["val_loss", "val_depth", "val_pose"] + ["val_" + k for k in dn + pn]
    res = {k: acc[1 + i].item() / n for i, k in enumerate(keys)}
    j = 1 + len(keys)
    na = max(acc[j + 2].item(), 1.0)
    res["val_absrel_init"] = acc[j].item() / na
    res["val_absrel_final"] = acc[j + 1].item() / na
    res["val_samples"] = int(acc[0].item())
    model.train()
    return res


# --------------------------------------------------------------------------- main
def main(argv=None):
    args = parse_args(argv)
    D = Dist()
    threads = args.threads or max(1, (os.cpu_count() or 1) // max(1, D.local_world))
    torch.set_num_threads(threads)
    cfg = build_config(args.preset, args.config_json)
    os.makedirs(args.out, exist_ok=True)
    ckpt_path = os.path.join(args.out, "last.pt")

    # data
    bs = {"auto": "auto", "yes": True, "no": False}[args.depth_byteswap]
    train_ds = make_dataset(args.data, "train", cfg, augment=not args.no_augment, seed=args.seed,
                            flip=not args.no_flip, split_file=args.split, depth_byteswap=bs)
    val_ds = make_dataset(args.data, "val", cfg, augment=False, split_file=args.val_split,
                          max_samples=args.val_max, depth_byteswap=bs)
    train_sampler = DistributedSampler(train_ds, num_replicas=D.world, rank=D.rank, shuffle=True,
                                       seed=args.seed, drop_last=True)
    val_sampler = DistributedSampler(val_ds, num_replicas=D.world, rank=D.rank, shuffle=False)
    steps_per_epoch = len(train_sampler) // args.batch
    if steps_per_epoch < 1:
        raise SystemExit(f"train split too small: {len(train_ds)} samples for batch {args.batch} "
                         f"x {D.world} processes")
    step_size = max(1, int(round(args.step_epochs * steps_per_epoch)))
    val_loader = DataLoader(val_ds, batch_size=args.batch, sampler=val_sampler,
                            num_workers=args.workers)

    # model / optimiser
    model = train_init(cfg, args.seed)
    if args.init_weights is not None and not args.resume:
        # Fine-tuning: every tensor comes from the checkpoint; load_state_dict is strict about
        # names and shapes, so only what leaves the weights' shapes alone may differ.
        start, _ = load_checkpoint(args.init_weights)
        model.load_state_dict(start.state_dict())
    model = model.to(D.device)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=args.lr, betas=(0.9, 0.999),
                           weight_decay=args.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step_size, gamma=args.gamma_lr)
    start_epoch, step, skip_batches, wall_prev = 0, 0, 0, 0.0
    if args.resume:
        if not os.path.exists(ckpt_path):
            raise SystemExit(f"--resume: {ckpt_path} does not exist")
        ck = torch.load(ckpt_path, map_location=D.device, weights_only=False)
        if ck["config"] != cfg.to_dict():
            raise SystemExit("--resume: the configuration differs from the checkpoint's")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        start_epoch, step = ck["epoch"], ck["step"]
        skip_batches, wall_prev = ck["batch_in_epoch"], ck["wall_s"]
        set_rng_state(ck["rng"])
        if args.lr_override is not None:
            for g in opt.param_groups:
                g["lr"] = args.lr_override
    ddp = TrainWrapper(model, every_iter=args.iter_loss)
    if D.on:
        ddp = DDP(ddp, device_ids=[D.local_rank] if D.cuda else None)

    dn, pn = loss_fields(cfg.stages)
    tfields = ["step", "epoch", "lr", "loss", "depth", "pose"] + dn + pn + ["wall_s", "step_s"]
    vfields = (["step", "epoch", "val_loss", "val_depth", "val_pose"] + ["val_" + k for k in dn + pn]
               + ["val_absrel_init", "val_absrel_final", "val_samples", "wall_s"])
    if D.main:
        keep = step if args.resume else None
        tlog = CsvLog(os.path.join(args.out, "train_log.csv"), tfields, keep)
        vlog = CsvLog(os.path.join(args.out, "val_log.csv"), vfields, keep)
        name = f"args_resume_step{step}.json" if args.resume else "args.json"
        with open(os.path.join(args.out, name), "w") as f:
            json.dump({"args": vars(args), "world_size": D.world, "threads": threads,
                       "steps_per_epoch": steps_per_epoch, "lr_step_size": step_size,
                       "train_samples": len(train_ds), "val_samples": len(val_ds),
                       "depth_byteswap": getattr(train_ds, "depth_byteswap", False),
                       "config": cfg.to_dict()}, f, indent=1)
        print(f"[train] {len(train_ds)} train / {len(val_ds)} val samples, world {D.world}, "
              f"batch {args.batch}/process, {steps_per_epoch} steps/epoch, StepLR every "
              f"{step_size} steps x{args.gamma_lr}, threads {threads}, start epoch {start_epoch} "
              f"step {step}, depth PNG byteswap "
              f"{getattr(train_ds, 'depth_byteswap', False)}", flush=True)

    t_start = time.time()

    def wall():
        return wall_prev + time.time() - t_start

    t_ckpt = [time.time()]

    def save(epoch, batch_in_epoch):
        t_ckpt[0] = time.time()
        if D.main:
            ck = {"model": model.state_dict(), "optimizer": opt.state_dict(),
                  "scheduler": sched.state_dict(), "epoch": epoch, "step": step,
                  "batch_in_epoch": batch_in_epoch, "rng": rng_state(), "wall_s": wall(),
                  "config": cfg.to_dict(), "args": vars(args)}
            tmp = ckpt_path + ".tmp"
            torch.save(ck, tmp)
            os.replace(tmp, ckpt_path)
        D.barrier()

    def run_val(epoch):
        res = validate(model, val_loader, cfg, args, D)
        if D.main:
            vlog.write({"step": step, "epoch": epoch, **res, "wall_s": wall()})
            print(f"[val] epoch {epoch} step {step}: loss {res['val_loss']:.5f} depth "
                  f"{res['val_depth']:.5f} pose {res['val_pose']:.5f} absrel init "
                  f"{res['val_absrel_init']:.4f} final {res['val_absrel_final']:.4f}", flush=True)
        return res

    stopped = False
    last_val_step = -1
    epoch = start_epoch
    while epoch < args.epochs and not stopped:
        train_sampler.set_epoch(epoch)
        train_ds.set_epoch(epoch)
        sampler = SkipSampler(train_sampler, skip_batches * args.batch)
        loader = DataLoader(train_ds, batch_size=args.batch, sampler=sampler,
                            num_workers=args.workers, drop_last=True)
        b_in_epoch = skip_batches
        skip_batches = 0
        t_prev = time.time()
        for batch in loader:
            batch = to_device(batch, D.device)
            out = ddp(batch_frames(batch, cfg), batch["intrinsics"])
            loss, ld, ld_per, lp, lp_per = compute_losses(out, batch, cfg, args, args.dyn_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if args.clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip)
            lr = opt.param_groups[0]["lr"]
            opt.step()
            sched.step()
            step += 1
            b_in_epoch += 1
            vals = torch.tensor([loss.item(), ld.item(), lp.item()] + [x.item() for x in ld_per]
                                + [x.item() for x in lp_per], dtype=torch.float64)
            vals = D.all_sum(vals.to(D.device)).cpu() / D.world
            now = time.time()
            if D.main and (step % args.log_every == 0 or step == 1):
                row = {"step": step, "epoch": epoch, "lr": lr, "loss": vals[0].item(),
                       "depth": vals[1].item(), "pose": vals[2].item(), "wall_s": wall(),
                       "step_s": now - t_prev}
                for i, k in enumerate(dn + pn):
                    row[k] = vals[3 + i].item()
                tlog.write(row)
                if step % 20 == 0 or step == 1:
                    print(f"[train] epoch {epoch} step {step} ({b_in_epoch}/{steps_per_epoch}) "
                          f"loss {vals[0].item():.5f} depth init {vals[3].item():.5f} last "
                          f"{vals[2 + len(dn)].item():.5f} pose {vals[2].item():.5f} lr {lr:.2e} "
                          f"{now - t_prev:.2f} s/step wall {wall() / 60:.1f} min", flush=True)
            t_prev = now
            stop = 0.0
            if args.max_minutes is not None and (time.time() - t_start) / 60 >= args.max_minutes:
                stop = 1.0
            if args.max_steps is not None and step >= args.max_steps:
                stop = 1.0
            ck = 1.0 if (time.time() - t_ckpt[0]) / 60 >= args.ckpt_minutes else 0.0
            flags = D.all_sum(torch.tensor([stop, ck], device=D.device))
            if flags[0].item() > 0:
                stopped = True
                break
            if flags[1].item() > 0 and b_in_epoch < steps_per_epoch:
                save(epoch, b_in_epoch)  # periodic, inside the epoch
        D.broadcast_buffers(model)
        if stopped and b_in_epoch < steps_per_epoch:
            save(epoch, b_in_epoch)  # resume continues inside this epoch
        else:
            epoch += 1
            if epoch % args.val_every == 0 or epoch == args.epochs:
                run_val(epoch - 1)
                last_val_step = step
            save(epoch, 0)
    if last_val_step != step:
        run_val(epoch if stopped else epoch - 1)

    # ---- export + per-rank state hash
    D.broadcast_buffers(model)
    model.eval()
    with open(os.path.join(args.out, f"rank{D.rank}_state.txt"), "w") as f:
        f.write(f"{state_hash(model)} {state_sum(model):.17g} step {step}\n")
    if D.main:
        cpu_model = model.to("cpu")
        save_checkpoint(cpu_model, os.path.join(args.out, "final.safetensors"), torch.float32)
        save_checkpoint(cpu_model, os.path.join(args.out, "final-f16.safetensors"),
                        torch.float16)
        print(f"[train] done: step {step}, wall {wall() / 60:.1f} min, wrote "
              f"{args.out}/final.safetensors and final-f16.safetensors", flush=True)
    D.barrier()
    D.close()


if __name__ == "__main__":
    main()
