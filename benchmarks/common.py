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
    from fmapjax.spectral import default_cache_dir

    return default_cache_dir()


def median_time(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)
