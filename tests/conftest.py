import numpy as np
import pytest

from surgvision.sim.detector import get_profile
from surgvision.sim.table_capture import simulate_dataset


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """Three simulated M1 captures of 8 views (made by our own simulator)."""
    out = tmp_path_factory.mktemp("sim_m1")
    simulate_dataset(out, 3, 8, get_profile("M1"), seed=7, show_progress=False)
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
