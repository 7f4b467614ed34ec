"""Compiled programs kept between processes (`fmapjax.programs`)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fmapjax import programs


def scaled_norms(x, w, power: int):
    return (jnp.abs(x) ** power).sum(1) * w


@pytest.fixture
def folder(tmp_path):
    programs.keep_in(tmp_path)
    yield tmp_path
    programs.keep_in(None)


def test_a_kept_program_is_written_once_read_back_and_agrees_with_jit(folder, rng):
    x, w = jnp.asarray(rng.normal(size=(7, 3)), jnp.float32), jnp.float32(2.0)
    expected = jax.jit(scaled_norms, static_argnums=2)(x, w, 3)
    f = programs.kept(scaled_norms, static_argnums=2)
    np.testing.assert_allclose(f(x, w, 3), expected, rtol=1e-6)
    assert len(list(folder.iterdir())) == 1
    # a new wrapper (as a new process has) reads the file back instead of tracing: a
    # function that would raise when traced proves it
    def broken(x, w, power):
        raise AssertionError("traced again")
    broken.__qualname__, broken.__name__ = scaled_norms.__qualname__, scaled_norms.__name__
    broken.__module__ = scaled_norms.__module__
    again = programs.kept(broken, static_argnums=2)
    np.testing.assert_allclose(again(x, w, 3), expected, rtol=1e-6)
    # another static value or input shape is another program
    f(x, w, 2)
    f(x[:5], w, 3)
    assert len(list(folder.iterdir())) == 3


def test_inside_a_trace_and_without_a_folder_it_is_the_plain_jit(folder, rng):
    f = programs.kept(scaled_norms, static_argnums=2)
    x = jnp.asarray(rng.normal(size=(4, 3)), jnp.float32)
    g = jax.grad(lambda x: f(x, jnp.float32(1.0), 2).sum())(x)
    np.testing.assert_allclose(g, 2 * x, rtol=1e-6)  # d/dx Σ x² = 2x
    assert not list(folder.iterdir())
    programs.keep_in(None)
    f(x, jnp.float32(1.0), 2)
    assert not list(folder.iterdir())


def test_a_damaged_program_file_is_made_again(folder, rng):
    x, w = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32), jnp.float32(1.0)
    programs.kept(scaled_norms, static_argnums=2)(x, w, 2)
    (path,) = folder.iterdir()
    path.write_bytes(b"not a program")
    out = programs.kept(scaled_norms, static_argnums=2)(x, w, 2)
    np.testing.assert_allclose(out, (x ** 2).sum(1), rtol=1e-6)
    assert path.read_bytes() != b"not a program"


def test_a_function_whose_executable_cannot_be_serialised_runs_as_the_plain_jit(folder):
    def host_square(x):  # a host callback has no serialised form
        return jax.pure_callback(lambda a: np.asarray(a) ** 2,
                                 jax.ShapeDtypeStruct(x.shape, x.dtype), x)
    x = jnp.arange(4.0)
    np.testing.assert_allclose(programs.kept(host_square)(x), x ** 2)
    assert not list(folder.iterdir())


def test_a_kept_solve_runs_in_a_new_process_and_stays_out_of_xla_cache(tmp_path):
    # A later process loads the executable without lowering it, so LAPACK's kernels must be
    # set up all the same (a solve segfaulted there); and XLA's persistent cache, as the
    # CLI sets it up, must hold no kept program: an executable read back from it
    # serialises without its code, and the next process could not run the kept file.
    import subprocess
    import sys

    code = ("import sys, jax.numpy as jnp, numpy as np; from fmapjax import cli, programs; "
            "cli._keep_compiled_programs(sys.argv[1]); "
            "solve = programs.kept(lambda a, b: jnp.linalg.solve(a, b)); "
            "a = np.array([[3.0, 1.0], [1.0, 2.0]], np.float32); "
            "print(np.asarray(solve(a, np.array([9.0, 8.0], np.float32))).tolist())")

    def run():
        done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                              text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        return eval(done.stdout)

    np.testing.assert_allclose(run(), [2.0, 3.0], rtol=1e-6)  # 3x + y = 9, x + 2y = 8
    (kept,) = (tmp_path / "programs").iterdir()
    np.testing.assert_allclose(run(), [2.0, 3.0], rtol=1e-6)
    assert list((tmp_path / "programs").iterdir()) == [kept]  # read back, not written again
    assert not list((tmp_path / "xla").glob("jit_bound*"))
