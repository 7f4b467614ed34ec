"""A dataset's preprocessing as independent jobs: each shape's eigenpairs and, for test
shapes, its all-pairs geodesic matrix, into the cache. Run here, one after another, or as
tasks on a Dask distributed cluster (a local one of N worker processes, or an existing
scheduler): the eigensolves and Dijkstra sweeps are single-shape and CPU-bound, so they
spread over processes and machines with no communication but the cache folder, which every
worker must see (a shared filesystem across machines).

Each job writes its results atomically (`spectral.cached_eigenpairs`,
`geodesics.distance_matrix`), so a killed worker leaves no partial entry (at most a
`*.tmp*` file beside them), and `missing` lists only the jobs whose entries are not
there: a re-run redoes just those.
"""

from __future__ import annotations

import dataclasses
import time

from fmapjax import frames, geodesics, spectral
from fmapjax.config import DataConfig
from fmapjax.data import datasets
from fmapjax.errors import InputError
from fmapjax.mesh import normalise


@dataclasses.dataclass(frozen=True)
class Job:
    """One shape of `data.dataset`: its eigenpairs (`data.k`) in the frame `alignment`,
    and with `geodesics` its geodesic matrix (test shapes, for scoring)."""

    name: str
    alignment: frames.Alignment
    geodesics: bool


def jobs(data: DataConfig, root=None) -> list[Job]:
    """Every shape of the dataset (all splits) as a `Job`."""
    from fmapjax.data.prepare import alignments_for

    names = datasets.shape_names(data.dataset, "all", root)
    test = set(datasets.shape_names(data.dataset, "test", root))
    rotations = alignments_for(data, names)
    return [Job(n, rotations[n], n in test) for n in names]


def missing(todo: list[Job], data: DataConfig, root=None, cache_dir=None) -> list[Job]:
    """The jobs of `todo` whose results `cache_dir` does not hold yet (sound entries only:
    a truncated or corrupt file counts as missing)."""
    out = []
    for job in todo:
        mesh = datasets.load_shape(data.dataset, job.name, root)
        # keyed as `prepare.prepare_shape` keys them: the spectrum on the mesh as given,
        # the geodesics on the unit mesh in its frame (what scoring reads)
        done = spectral.is_cached(normalise(mesh), data.k, cache_dir) and (
            not job.geodesics
            or geodesics.is_cached(normalise(frames.apply(mesh, job.alignment)), cache_dir))
        if not done:
            out.append(job)
    return out


def run_job(job: Job, data: DataConfig, root, cache_dir) -> tuple[str, float]:
    """Compute one job's results into `cache_dir`; returns (shape name, seconds). What a
    worker runs: it needs only the dataset folder and the cache folder."""
    from fmapjax.data.prepare import prepare_shape

    t0 = time.perf_counter()
    mesh = datasets.load_shape(data.dataset, job.name, root)
    shape = prepare_shape(job.name, mesh, job.alignment, data, cache_dir)
    if job.geodesics:
        geodesics.distance_matrix(shape.mesh, cache_dir=cache_dir)
    return job.name, time.perf_counter() - t0


def run(todo: list[Job], data: DataConfig, root, cache_dir, workers: int = 1,
        scheduler: str | None = None, progress=None) -> list[tuple[str, float]]:
    """Run `todo` (`run_job` each) and return [(shape name, seconds)] in the order they
    finished. workers = 1 and no scheduler: here, in order. Else on Dask distributed: a
    local cluster of `workers` processes (one thread each), or the cluster at `scheduler`
    (an address such as tcp://host:8786; its workers must see `root` and `cache_dir` at
    the same paths). `progress(iterable, total)` wraps the loop over finished jobs."""
    if cache_dir is None:
        raise InputError("preprocessing writes into a cache folder: give one")
    if workers < 1:
        raise InputError(f"--workers {workers}: give at least 1")
    wrap = progress or (lambda it, total: it)
    if workers == 1 and scheduler is None:
        return [run_job(j, data, root, cache_dir) for j in wrap(todo, len(todo))]
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("--workers / --scheduler run on Dask distributed: "
                         "pip install 'fmapjax[cluster]'") from None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    else:
        cluster = scheduler
    try:
        with Client(cluster) as client:
            futures = [client.submit(run_job, j, data, root, cache_dir, pure=False)
                       for j in todo]
            return [f.result() for f in wrap(as_completed(futures), len(todo))]
    finally:
        if scheduler is None:
            cluster.close()
