import numpy as np
import pytest

from surgvision.data import dataset
from surgvision.detection import train_detector
from surgvision.sim.detector import get_profile
from surgvision.sim.singles import write_singles
from surgvision.sim.table_capture import simulate_dataset


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """Three simulated M1 captures of 8 views (made by our own simulator)."""
    out = tmp_path_factory.mktemp("sim_m1")
    simulate_dataset(out, 3, 8, get_profile("M1"), seed=7, show_progress=False)
    return out


@pytest.fixture(scope="session")
def singles(tmp_path_factory):
    """Single-instrument photos of 3 procedural classes (made by our own simulator)."""
    return write_singles(tmp_path_factory.mktemp("singles"))


@pytest.fixture(scope="session")
def trained(singles, tmp_path_factory):
    """The classical detector trained on ``singles``, and its model path (per-view and service tests)."""
    out = tmp_path_factory.mktemp("model") / "det"
    return train_detector(singles, out=out, show_progress=False), out


@pytest.fixture(scope="session")
def real_detector(tmp_path_factory):
    """The classical detector trained on the held-out protocol's part of the real singles photos
    (photos 1-8, empty tables 52-65), and its model path: trained once for the tests on real
    validation images and on the A0 capture (the slowest training of the suite)."""
    real = dataset("rsn-instruments-2022")
    if real is None:
        pytest.skip("real data rsn-instruments-2022 not found (set SURGVISION_DATA)")
    out = tmp_path_factory.mktemp("real_model") / "det"
    det = train_detector(real / "singles", out=out, photos=range(1, 9), backgrounds=range(52, 66),
                         show_progress=False)
    return det, out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
