"""Helpers shared by the benchmark scripts: thread pinning, machine facts, FAUST_r access."""
import os
import platform
import statistics
import time
from pathlib import Path


def pin_threads(n: int = 1) -> dict:
    """Environment for n-thread BLAS/OpenMP/XLA; set before numpy/jax import."""
    env = {"OMP_NUM_THREADS": str(n), "OPENBLAS_NUM_THREADS": str(n), "MKL_NUM_THREADS": str(n)}
    if n == 1:
        env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    os.environ.update(env)
    return env


def machine() -> str:
    load = os.getloadavg()
    return (f"{platform.machine()} {os.cpu_count()}-core CPU, {platform.python_version()}, "
            f"load {load[0]:.2f}, {time.strftime('%Y-%m-%d')}")


def data_root() -> Path:
    return Path(os.environ.get("FMAPJAX_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def cache_dir() -> Path:
    """Where the benchmarks cache spectra and geodesics: the command line's cache folder."""
    from fmapjax.files import default_cache_dir

    return default_cache_dir()


def median_time(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def truth_fmap(s1, s2, corr1, corr2, k: int):
    """C12 (k, k) of the ground truth between two prepared shapes (`Shape` or `Spectrum`
    with a mesh): every vertex of s2 takes the s1 match of its nearest ground-truth point
    (corr2: s2's rows of the points, corr1: s1's), then C12 = evecs_trans2[:k]
    evecs1[p2p_21, :k]. The start no network can better, for a refinement's ceiling."""
    import jax.numpy as jnp
    from scipy.spatial import cKDTree

    from fmapjax import fmap

    vertices2 = s2.mesh.vertices
    p2p_21 = corr1[cKDTree(vertices2[corr2]).query(vertices2)[1]]
    return fmap.from_p2p(jnp.asarray(p2p_21), jnp.asarray(s1.evecs[:, :k]),
                         jnp.asarray(s2.evecs_trans[:k]))
