"""Traced programs kept between processes (`fmapjax.programs`)."""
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


def test_a_function_jax_cannot_export_runs_as_the_plain_jit(folder):
    def host_square(x):  # a host callback has no exported form
        return jax.pure_callback(lambda a: np.asarray(a) ** 2,
                                 jax.ShapeDtypeStruct(x.shape, x.dtype), x)
    x = jnp.arange(4.0)
    np.testing.assert_allclose(programs.kept(host_square)(x), x ** 2)
    assert not list(folder.iterdir())
