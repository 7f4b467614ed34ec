"""Training shapes streamed from the cache (data.stream): the same shapes and batches as
held in memory, with at most `keep` of them in memory at once."""
import dataclasses

import numpy as np
import pytest

from fmapjax import config as C, spectral
from fmapjax.data import prepare, synthetic
from fmapjax.errors import InputError


def test_a_streamed_training_set_gives_the_batches_of_one_in_memory(tmp_path, monkeypatch):
    synthetic.write_dataset(tmp_path / "GEN", n_shapes=7, n_vertices=500, n_test=1)
    data = C.DataConfig(dataset="GEN", alignment="random", k=10, n_points=200)
    cache = tmp_path / "cache"
    held = prepare.training_shapes(data, (), tmp_path, cache)
    streamed = prepare.training_shapes(dataclasses.replace(data, stream=True), (), tmp_path, cache)
    assert isinstance(streamed, prepare.ShapeStore) and len(streamed) == len(held) == 6
    assert not streamed._held  # nothing kept from the pass that filled the cache
    streamed.keep = 3
    spectral.clear_memo()
    calls = []
    monkeypatch.setattr(spectral, "eigenpairs", lambda *a: calls.append(a))
    for step in range(4):
        a = prepare.sample_batch(held, 4, 200, seed=0, step=step)
        b = prepare.sample_batch(streamed, 4, 200, seed=0, step=step)
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
        assert len(streamed._held) <= 3
    assert not calls  # read from the cache, never decomposed again
    assert [s.name for s in streamed[1:3]] == [s.name for s in held[1:3]]
    with pytest.raises(InputError, match="cache folder"):
        prepare.training_shapes(dataclasses.replace(data, stream=True), (), tmp_path, None)
