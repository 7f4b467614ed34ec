"""The shipped checkpoint (`faust_cpu/`: params as float16 msgpack, the config they were
trained with, meta.json with the command and figures): `load()` gives a `model.Model`."""

from __future__ import annotations

from fmapjax.model import SHIPPED, Model, is_saved

DEFAULT = SHIPPED


def available() -> bool:
    """True if the shipped model is installed."""
    return is_saved(SHIPPED)


def load() -> Model:
    """The shipped model, as `fmapjax.model.load()`."""
    from fmapjax.model import load as load_model

    return load_model()
