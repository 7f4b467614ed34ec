import os
from pathlib import Path

import numpy as np
import pytest

DATA = Path(os.environ.get("FMAPJAX_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))


@pytest.fixture(scope="session")
def data_root():
    if not (DATA / "FAUST_r").is_dir():
        pytest.skip(f"shared data not found at {DATA} (set FMAPJAX_DATA)")
    return DATA


@pytest.fixture
def cache_dir(tmp_path):
    return tmp_path / "cache"


@pytest.fixture(scope="session")
def shared_cache(tmp_path_factory):
    """One spectrum and geodesic cache for the tests on the benchmark data: entries are
    keyed by the mesh's content, so tests that decompose the same shapes share them."""
    return tmp_path_factory.mktemp("shared_cache")


@pytest.fixture(scope="session")
def limb_pair():
    from fmapjax.data import synthetic

    s1 = synthetic.limb(1500, angle=0.0, seed=1)
    s2 = synthetic.limb(1600, angle=40.0, seed=2)
    return s1, s2, synthetic.ground_truth_p2p(s1, s2)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(0)
