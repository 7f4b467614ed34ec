"""The shipped checkpoints, each params as float16 msgpack, the config they were trained
with and meta.json with the command and figures: `faust_cpu/`, the full-shape model
(`load()` gives it as a `model.Model`; since 2026-12-18 the one below fine-tuned on points
drawn on the surface), `faust_cpu_vertices/`, the full-shape model shipped before it
(vertex input; `fmapjax match --checkpoint fmapjax/pretrained/faust_cpu_vertices`, and the
start of `experiments/faust_surface_ft.toml`), `shrec16_partial/`, the partial model
(`model.SHIPPED_PARTIAL`), and `shrec16_partial_ft/`, its fine-tune through the solve
(`experiments/shrec16_partial_ft.toml`; the two are `matching.SHIPPED_PARTIALS`, the pair
`fmapjax match --partial` pools), `smal_cpu/`, the
animal model (SMAL_r; `fmapjax match --checkpoint smal_cpu`; since 2026-12-21 the one below
fine-tuned on surface points), with its frame reference (`frame_reference.off`, which SRC
is aligned to), and `smal_cpu_vertices/`, the animal model shipped before it (vertex
input; the start of `experiments/smal_surface_ft.toml`)."""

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
