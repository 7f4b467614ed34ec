"""Preprocessing as jobs on Dask workers: the results are the ones computed here, a run
killed part-way leaves only sound entries, and a re-run computes only what is missing."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fmapjax import cli, config as C, geodesics, spectral
from fmapjax.data import datasets, preprocess, prepare, synthetic
from fmapjax.mesh import normalise

pytest.importorskip("dask.distributed")

DATA = C.DataConfig(dataset="GEN", alignment="none", k=12)


def entries(cache):
    """The cache's finished entries (a killed job can leave a *.tmp* file only)."""
    return sorted(p for p in cache.rglob("*.np[yz]") if ".tmp" not in p.name)


def test_jobs_on_dask_workers_fill_the_cache_as_a_run_here_does(tmp_path, monkeypatch):
    synthetic.write_dataset(tmp_path / "GEN", n_shapes=6, n_vertices=600, n_test=2)
    cache = tmp_path / "cache"
    every = preprocess.jobs(DATA, tmp_path)
    assert len(every) == 6 and sum(j.geodesics for j in every) == 2
    done = preprocess.run(every, DATA, tmp_path, cache, workers=2)
    assert sorted(name for name, _ in done) == sorted(j.name for j in every)
    assert len(entries(cache / "spectra")) == 6 and len(entries(cache / "geodesics")) == 2
    assert preprocess.missing(every, DATA, tmp_path, cache) == []
    # what the workers wrote is what training and scoring read, with nothing recomputed
    spectral.clear_memo()
    calls = []
    monkeypatch.setattr(spectral, "eigenpairs", lambda *a: calls.append(a))
    shapes = prepare.prepare(DATA, "all", tmp_path, cache)
    assert not calls
    monkeypatch.undo()
    fresh = spectral.eigenpairs(shapes[0].mesh, 12)
    np.testing.assert_allclose(shapes[0].evecs, fresh.evecs, atol=1e-5)
    by_name = {s.name: s for s in shapes}
    test = [j for j in every if j.geodesics]
    unit = by_name[test[0].name].mesh
    d = geodesics.distance_matrix(unit, cache_dir=cache)
    assert isinstance(d, np.memmap) and d.shape == (unit.n_vertices,) * 2  # read, not made
    # a torn entry and a lost one are missing again, and only they
    torn = next(j for j in every if not j.geodesics)
    key = spectral.mesh_key(normalise(datasets.load_shape("GEN", torn.name, tmp_path)),
                            "voronoi")
    path = cache / "spectra" / f"{key}.npz"
    path.write_bytes(path.read_bytes()[:100])
    del d
    (cache / "geodesics" / f"{spectral.mesh_key(unit, 'dijkstra')}.npy").unlink()
    assert preprocess.missing(every, DATA, tmp_path, cache) == [
        j for j in every if j in (torn, test[0])]


def test_a_killed_run_leaves_sound_entries_and_the_rerun_does_the_rest(tmp_path, capsys):
    synthetic.write_dataset(tmp_path / "GEN", n_shapes=16, n_vertices=2500, n_test=2)
    cache = tmp_path / "cache"
    cmd = [sys.executable, "-m", "fmapjax.cli", "--cache-dir", str(cache), "preprocess",
           "GEN", "--data-root", str(tmp_path), "--workers", "2",
           "--set", 'data.alignment="none"', "--set", "data.k=12"]
    run = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    deadline = time.time() + 300
    while not entries(cache) and run.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(run.pid, signal.SIGKILL)  # the client, the scheduler and the workers
    run.wait()
    written = entries(cache)
    assert written, "the run was killed before it wrote anything"
    every = preprocess.jobs(DATA, tmp_path)
    todo = preprocess.missing(every, DATA, tmp_path, cache)
    # killed part-way; what it finished is sound (read as done, not as missing)
    assert 0 < len(todo) < len(every), (len(written), len(todo))
    assert cli.main(["--cache-dir", str(cache), "preprocess", "GEN", "--data-root",
                     str(tmp_path), "--workers", "2", "--set", 'data.alignment="none"',
                     "--set", "data.k=12"]) == 0
    out = capsys.readouterr().out
    assert f"{len(every) - len(todo)} of {len(every)} shapes already" in out
    assert f"in {len(todo)} jobs" in out
    assert preprocess.missing(every, DATA, tmp_path, cache) == []


def test_jobs_run_on_an_existing_scheduler(tmp_path):
    # `--scheduler ADDRESS`: a cluster started elsewhere (here, in this process), whose
    # workers see the same folders; it is left running for its owner
    from dask.distributed import LocalCluster

    synthetic.write_dataset(tmp_path / "GEN", n_shapes=3, n_vertices=500, n_test=1)
    cache = tmp_path / "cache"
    every = preprocess.jobs(DATA, tmp_path)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        done = preprocess.run(every, DATA, tmp_path, cache, scheduler=cluster.scheduler_address)
        assert cluster.scheduler.status.name == "running"  # not closed by the run
    assert sorted(name for name, _ in done) == sorted(j.name for j in every)
    assert preprocess.missing(every, DATA, tmp_path, cache) == []
