"""--resume continues exactly: a run stopped inside epoch 0 and resumed ends with the same
weights (and log) as the uninterrupted run."""
import csv
import os
import subprocess
import sys

import pytest

from conftest import REF, SMALL_CONFIG

TRAIN = os.path.join(REF, "train.py")


def _run(data, out, *extra):
    cmd = [sys.executable, TRAIN, "--data", data, "--preset", "tiny", "--config-json",
           SMALL_CONFIG, "--out", out, "--batch", "2", "--workers", "0", "--threads", "1",
           "--lr", "1e-3", "--step-epochs", "0.75", "--seed", "3", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def _state(out):
    return open(os.path.join(out, "rank0_state.txt")).read().split()[0]


def _losses(out):
    with open(os.path.join(out, "train_log.csv")) as f:
        return [(r["step"], r["loss"], r["lr"]) for r in csv.DictReader(f)]


@pytest.mark.slow
def test_resume_is_exact(fake_sim_small, tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    _run(fake_sim_small, a, "--epochs", "2")                      # 4 steps / epoch
    _run(fake_sim_small, b, "--epochs", "2", "--max-steps", "3")  # stops inside epoch 0
    _run(fake_sim_small, b, "--epochs", "2", "--resume")
    assert _state(a) == _state(b)
    assert _losses(a) == _losses(b)
    assert len(_losses(a)) == 8
    # StepLR on steps: step size round(0.75 * 4) = 3
    lrs = [float(x[2]) for x in _losses(a)]
    assert lrs[:3] == [1e-3] * 3 and lrs[3] == pytest.approx(5e-4) and lrs[6] == pytest.approx(2.5e-4)
    for f in ("last.pt", "final.safetensors", "final-f16.safetensors", "val_log.csv"):
        assert os.path.exists(os.path.join(b, f))
