"""Real benchmark files (skipped where ../shared/data is absent; CI has it)."""
import numpy as np
import pytest

from fmapjax import mesh as M
from fmapjax.spectral import eigenpairs

SETS = {"FAUST_r": ("tr_reg_*.off", 5000), "SCAPE_a": ("mesh*.off", 12500)}


@pytest.mark.parametrize("name", sorted(SETS))
def test_every_shape_loads_preprocesses_and_has_valid_ground_truth(data_root, name):
    pattern, n_ref = SETS[name]
    files = sorted((data_root / name / "off").glob(pattern))
    assert len(files) == {"FAUST_r": 100, "SCAPE_a": 20}[name]
    for f in files:
        m = M.read_mesh(f)
        vts = np.loadtxt(data_root / name / "corres" / (f.stem + ".vts"), dtype=np.int64)
        assert vts.shape == (n_ref,), f
        assert vts.min() >= 1 and vts.max() <= m.n_vertices, f  # 1-based vertex indices
        spec = eigenpairs(M.normalise(m), 10)
        assert abs(spec.evals[0]) < 1e-6 and (np.diff(spec.evals) >= 0).all(), f
