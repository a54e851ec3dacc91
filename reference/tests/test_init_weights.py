"""--init-weights starts a run from a checkpoint's weights (fine-tuning, also with other refine
offsets, which leave the tensor shapes alone), refuses one whose shapes differ, and --stage-gamma
changes the weighting of the outputs' losses."""
import json
import os
import subprocess
import sys

import pytest
import torch

from conftest import REF, SMALL_CONFIG

from ctadepth_ref.checkpoint import load_checkpoint
from ctadepth_ref.losses import depth_loss, gamma_weights

TRAIN = os.path.join(REF, "train.py")


def _run(data, out, config, *extra, check=True):
    cmd = [sys.executable, TRAIN, "--data", data, "--preset", "tiny", "--config-json", config,
           "--out", out, "--batch", "2", "--workers", "0", "--threads", "1", "--lr", "1e-3",
           "--seed", "3", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if check:
        assert r.returncode == 0, r.stdout + r.stderr
    return r


@pytest.mark.slow
def test_fine_tuning_starts_from_the_given_weights(fake_sim_small, tmp_path):
    base, fresh, tuned = (str(tmp_path / n) for n in ("base", "fresh", "tuned"))
    _run(fake_sim_small, base, SMALL_CONFIG, "--max-steps", "4")
    start = os.path.join(base, "final.safetensors")
    wide = json.dumps({**json.loads(SMALL_CONFIG), "refine_offsets": [-2, 2],
                       "lge_offsets": [-2, -1, 1]})
    _run(fake_sim_small, fresh, wide, "--max-steps", "1", "--lr", "0")
    _run(fake_sim_small, tuned, wide, "--max-steps", "1", "--lr", "0", "--init-weights", start)
    # With lr 0 the weights written are the starting ones: the checkpoint's, not a new init.
    base_model, _ = load_checkpoint(start)
    tuned_model, cfg = load_checkpoint(os.path.join(tuned, "final.safetensors"))
    fresh_model, _ = load_checkpoint(os.path.join(fresh, "final.safetensors"))
    assert cfg.refine_offsets == [-2, 2]
    b, t, f = base_model.state_dict(), tuned_model.state_dict(), fresh_model.state_dict()
    weights = [k for k in b if k.endswith("weight")]
    assert all(torch.equal(b[k], t[k]) for k in weights)
    assert not all(torch.equal(b[k], f[k]) for k in weights)


@pytest.mark.slow
def test_init_weights_of_another_shape_is_refused(fake_sim_small, tmp_path):
    base = str(tmp_path / "base")
    _run(fake_sim_small, base, SMALL_CONFIG, "--max-steps", "1")
    wider = json.dumps({**json.loads(SMALL_CONFIG), "hidden_dim": 40})
    r = _run(fake_sim_small, str(tmp_path / "bad"), wider, "--max-steps", "1", "--init-weights",
             os.path.join(base, "final.safetensors"), check=False)
    assert r.returncode != 0
    assert "size mismatch" in r.stderr


def test_stage_gamma_weights_the_outputs():
    assert gamma_weights(4, 1.0) == pytest.approx([0.25] * 4)
    gt = torch.full((1, 1, 4, 4), 10.0)
    preds = [torch.full((1, 1, 4, 4), v) for v in (0.2, 0.1, 0.1, 0.1)]  # |err| 0.1, 0, 0, 0
    spec, _ = depth_loss(preds, gt, gamma=0.85)
    flat, _ = depth_loss(preds, gt, gamma=1.0)
    assert flat.item() == pytest.approx(0.25 * 0.1)
    assert spec.item() == pytest.approx(gamma_weights(4, 0.85)[0] * 0.1)
    assert spec.item() < flat.item()
