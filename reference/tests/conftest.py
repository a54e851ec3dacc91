import os
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
REF = os.path.dirname(HERE)
sys.path.insert(0, REF)
sys.path.insert(0, HERE)

from fake_sim import write_fake_sim  # noqa: E402

# A small network config for fast training tests (64x96 input, tiny widths).
SMALL_CONFIG = '{"height": 64, "width": 96}'


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: multi-process / multi-step training runs")


@pytest.fixture(scope="session")
def fake_sim_tiny(tmp_path_factory):
    """4 sequences x 10 frames at the tiny preset's 96x288."""
    return write_fake_sim(str(tmp_path_factory.mktemp("sim96")), seqs=4, frames=10, height=96,
                          width=288, seed=1)


@pytest.fixture(scope="session")
def fake_sim_small(tmp_path_factory):
    """4 sequences x 8 frames at 64x96 (train: 2 sequences x 4 samples)."""
    return write_fake_sim(str(tmp_path_factory.mktemp("sim64")), seqs=4, frames=8, height=64,
                          width=96, seed=2)
