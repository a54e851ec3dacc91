"""train.py under torchrun with 2 CPU processes (gloo): both ranks end with identical weights
(DDP all-reduces the gradients; BatchNorm running statistics are rank 0's, as DDP broadcasts
them), and the checkpoint loads through the reference's load_checkpoint."""
import os
import socket
import subprocess
import sys

import pytest
import torch

from conftest import REF, SMALL_CONFIG

TRAIN = os.path.join(REF, "train.py")


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def run_ddp(data, out, steps=3, nproc=2):
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}",
           "--master_addr=127.0.0.1", f"--master_port={_free_port()}", TRAIN,
           "--data", data, "--preset", "tiny", "--config-json", SMALL_CONFIG, "--out", out,
           "--batch", "2", "--workers", "0", "--threads", "1", "--epochs", "2",
           "--max-steps", str(steps), "--lr", "1e-3"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout + r.stderr


@pytest.mark.slow
def test_ddp_two_ranks_identical(fake_sim_small, tmp_path):
    out = str(tmp_path / "ddp")
    log = run_ddp(fake_sim_small, out)
    assert "world 2" in log
    s0 = open(os.path.join(out, "rank0_state.txt")).read().split()
    s1 = open(os.path.join(out, "rank1_state.txt")).read().split()
    print("rank0:", " ".join(s0))
    print("rank1:", " ".join(s1))
    assert s0[0] == s1[0]  # sha256 of the whole state_dict
    assert s0[-1] == "3"   # steps done
    # only rank 0 writes logs / checkpoints; 3 steps logged
    lines = open(os.path.join(out, "train_log.csv")).read().strip().splitlines()
    assert len(lines) == 1 + 3
    from ctadepth_ref.checkpoint import load_checkpoint
    model, cfg = load_checkpoint(os.path.join(out, "final.safetensors"))
    assert (cfg.height, cfg.width) == (64, 96)
    # the weights changed from the init (training happened on both ranks)
    from ctadepth_ref.train_utils import train_init
    init = train_init(cfg, 0).state_dict()
    diff = max(float((model.state_dict()[k] - init[k]).abs().max()) for k in init
               if init[k].is_floating_point())
    assert diff > 0
