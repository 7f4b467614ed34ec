"""The shipped checkpoint: network params (float16 msgpack) and the config they were
trained with (alignment, scale normalisation, k), loaded as float32."""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT = HERE / "faust_cpu"


def available(folder: Path = DEFAULT) -> bool:
    return (Path(folder) / "params.msgpack").is_file() and (Path(folder) / "config.json").is_file()


def save(params, config, folder, meta: dict) -> None:
    """Write params.msgpack (float16), config.json and meta.json (command, figures)."""
    import jax
    import numpy as np
    from flax import serialization

    from fmapjax.config import to_dict

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    half = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float16), params)
    (folder / "params.msgpack").write_bytes(serialization.msgpack_serialize(half))
    (folder / "config.json").write_text(json.dumps(to_dict(config), indent=1))
    (folder / "meta.json").write_text(json.dumps(meta, indent=1))


def load(folder=DEFAULT):
    """(params as float32, ExperimentConfig) of a saved checkpoint folder."""
    import jax
    import jax.numpy as jnp
    from flax import serialization

    from fmapjax.config import from_dict
    from fmapjax.errors import InputError

    folder = Path(folder)
    if not available(folder):
        raise InputError(f"{folder}: no pretrained checkpoint (params.msgpack, config.json)")
    raw = serialization.msgpack_restore((folder / "params.msgpack").read_bytes())
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), raw)
    config = from_dict(json.loads((folder / "config.json").read_text()), str(folder))
    return params, config
