"""A trained feature network as one object: its params, the config it was trained with,
and the inference it implies (shape preparation, features, the learned match).

`load(path)` reads the shipped model (path None), a saved model folder (params.msgpack as
float16 + config.json, as `save` writes and `fmapjax/pretrained/` ships) or a training run
folder (its latest orbax checkpoint). Either folder may hold `frame_reference.off`: a
training shape in the frame the model was trained in (`data.frame_reference`), which
`fmapjax match` aligns SRC to. Everything downstream (`align`, `matching`, the CLI) takes
a `Model`.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from fmapjax.config import ExperimentConfig, to_dict
from fmapjax.data.prepare import Shape, prepare_shape
from fmapjax.errors import InputError
from fmapjax.files import atomic_path, atomic_write, atomic_write_text
from fmapjax.frames import Alignment
from fmapjax.mesh import Mesh

SHIPPED = Path(__file__).resolve().parent / "pretrained" / "faust_cpu"
SHIPPED_PARTIAL = SHIPPED.parent / "shrec16_partial"  # `fmapjax match --partial`
FRAME_REFERENCE = "frame_reference.off"
PROJECTIONS_KEPT = 8
_PROJECTIONS: collections.OrderedDict = collections.OrderedDict()  # `Model.projection`


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """params: the network's pytree (float32); config: the `ExperimentConfig` it was
    trained with (network, data frame and scale, k, inference settings in `config.eval`);
    label: where it came from, for messages; frame_reference: a training shape as the
    model saw it (turned into the training frame, centred, unit area), or None: the frame
    a new shape is aligned to (`matching.match`; None: the human rule,
    `align.geometric_rotation`, with the toe vote)."""

    params: Any
    config: ExperimentConfig
    label: str = ""
    frame_reference: Mesh | None = None

    @property
    def human_rules(self) -> bool:
        """True where no frame reference is kept: a new shape's frame then comes from the
        rules written for humans (up the longest axis, the toe vote, the agreement check)."""
        return self.frame_reference is None

    def with_eval(self, **settings) -> "Model":
        """This model with other inference settings (`EvalConfig` fields), e.g.
        `with_eval(frame_angles=(90, 45))`; the params are shared."""
        config = dataclasses.replace(self.config,
                                     eval=dataclasses.replace(self.config.eval, **settings))
        return dataclasses.replace(self, config=config)

    def prepare(self, name: str, mesh: Mesh, alignment: Alignment, cache_dir=None,
                k: int = 0) -> Shape:
        """`mesh` turned by `alignment`, at unit area, with the `config.k_spectrum`
        eigenpairs inference needs (at least `k`) and the network input at the training
        scale."""
        data = self.config.inference_data()
        if k > data.k:
            data = dataclasses.replace(data, k=k)
        return prepare_shape(name, mesh, alignment, data, cache_dir)

    def features(self, shape: Shape):
        """(n, d) per-vertex features as `config.eval` says: from every vertex, averaged over
        `orders` point orders, or from points drawn on the surface."""
        from fmapjax.nets.pointnet2 import learned_features, surface_features

        options = self.config.eval
        if options.points == "vertices":
            return learned_features(self.config.net, self.params, shape.xyz, options.orders)
        if options.points == "surface":
            return surface_features(self.config.net, self.params, shape.xyz, shape.mesh.faces,
                                    options.surface_points, options.orders)
        raise InputError(f"eval.points={options.points!r}: use 'vertices' or 'surface'")

    def projection(self, shape: Shape):
        """(k, d) sampled spectral projection of the features (`pipeline.sampled_projection`):
        the cheap estimate for searches over many frames of one shape. The last few are
        kept in memory, keyed by what the draws read of `shape`: a match projects SRC in
        its frame twice (the frame refit, then the agreement check), each a feature pass."""
        from fmapjax.pipeline import sampled_projection

        k, points = self.config.data.k, self.config.data.points
        h = hashlib.blake2b(digest_size=16)
        for a in (shape.mesh.vertices, shape.mesh.faces, shape.xyz, shape.evecs[:, :k]):
            h.update(np.ascontiguousarray(a).tobytes())
        key = (h.hexdigest(), k, points)
        hit = _PROJECTIONS.get(key)
        # the entry holds its params and network config, so `is` cannot meet a reused id
        if hit is None or hit[0] is not self.params or hit[1] is not self.config.net:
            hit = (self.params, self.config.net,
                   sampled_projection(self.config.net, self.params, shape, k, points=points))
            _PROJECTIONS[key] = hit
            while len(_PROJECTIONS) > PROJECTIONS_KEPT:
                _PROJECTIONS.popitem(last=False)
        _PROJECTIONS.move_to_end(key)
        return hit[2]

    def match(self, shape1: Shape, shape2: Shape, refine: bool = True, feats=None):
        """(C12, p2p_21, p2p_21 after ZoomOut or None) between two prepared shapes, with
        `config.eval`'s settings (`pipeline.match_features`); `feats` = (F1, F2) reuses
        features already computed (either may be None: computed here)."""
        from fmapjax.pipeline import match_features

        f1, f2 = feats if feats is not None else (None, None)
        f1 = self.features(shape1) if f1 is None else f1
        f2 = self.features(shape2) if f2 is None else f2
        return match_features(f1, shape1, f2, shape2, self.config.data.k, self.config.eval,
                              refine)

    def adapted(self, shape1: Shape, shape2: Shape, steps: int, seed: int = 0,
                lr: float | None = None) -> "Model":
        """A copy of this model fine-tuned on the pair (shape1, shape2) (prepared by
        `prepare`) for `steps` steps of its training loss (`train.adapt`); this model is
        left as it is. steps = 0: this model."""
        from fmapjax.data.prepare import truncated
        from fmapjax.train import adapt

        if steps == 0:
            return self
        k, evals = self.config.data.k, self.config.data.evals
        params = adapt(self.params, self.config, truncated(shape1, k, evals),
                       truncated(shape2, k, evals), steps, seed, lr)
        return dataclasses.replace(self, params=params,
                                   label=f"{self.label}, adapted for {steps} steps")

    def pair_maps(self, shapes: list[Shape], progress=None, adapt: int = 0):
        """`pair_maps(s1, s2) -> (p2p_21, p2p_21 after ZoomOut, {})` between any two of
        `shapes`, as `evaluate.pair_errors` takes it: each shape's features computed once,
        here (`progress(iterable, desc)` wraps that loop); with `adapt` > 0, by a copy
        fine-tuned on each pair for that many steps (`adapted`), its features computed
        per pair."""
        if adapt:
            def adapted_maps(s1: Shape, s2: Shape):
                _, p2p, p2p_zo = self.adapted(s1, s2, adapt).match(s1, s2)
                return p2p, p2p_zo, {"adapt": adapt}

            return adapted_maps
        it = progress(shapes, "features") if progress else shapes
        feats = {s.name: self.features(s) for s in it}

        def pair_maps(s1: Shape, s2: Shape):
            _, p2p, p2p_zo = self.match(s1, s2, feats=(feats[s1.name], feats[s2.name]))
            return p2p, p2p_zo, {}

        return pair_maps

    def match_partial(self, pair, refine: bool = True, feats_full=None):
        """(C12 (r, k), p2p_21, p2p_21 after ZoomOut or None, `pipeline.PartialFrame` or
        None) of a prepared `PartialPair` (`pipeline.match_partial`, with `config.eval`'s
        ZoomOut and `config.partial`'s ridge); with `config.eval.frame_angles` or
        `frame_any`, in the frame of the partial shape's input that
        `pipeline.search_partial_frame` finds (else the input's own, and None). `feats_full`
        reuses the full shape's features."""
        from fmapjax.pipeline import match_partial, search_partial_frame

        f1 = self.features(pair.full) if feats_full is None else feats_full
        args = (pair, self.config.data.k, self.config.eval, self.config.partial.ridge, refine)
        if self.config.eval.frame_angles or self.config.eval.frame_any:
            def features_of(xyz):
                return self.features(dataclasses.replace(pair.partial, xyz=xyz))

            return search_partial_frame(features_of, f1, *args)
        return (*match_partial(f1, self.features(pair.partial), *args), None)


def is_saved(folder) -> bool:
    """True if `folder` is a saved model folder (params.msgpack and config.json)."""
    folder = Path(folder)
    return (folder / "params.msgpack").is_file() and (folder / "config.json").is_file()


def save(model: Model, folder, meta: dict) -> None:
    """Write params.msgpack (float16), config.json, meta.json (command, figures) and the
    frame reference if the model has one, each atomically."""
    import jax
    from flax import serialization

    folder = Path(folder)
    half = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float16), model.params)
    atomic_write(folder / "params.msgpack",
                 lambda f: f.write(serialization.msgpack_serialize(half)))
    atomic_write_text(folder / "config.json", json.dumps(to_dict(model.config), indent=1))
    atomic_write_text(folder / "meta.json", json.dumps(meta, indent=1))
    if model.frame_reference is not None:
        save_frame_reference(folder, model.frame_reference)
    else:  # a frame left by a model saved here before is not this model's
        (folder / FRAME_REFERENCE).unlink(missing_ok=True)


def save_frame_reference(folder, mesh: Mesh) -> None:
    """Write `mesh` (a training shape in the training frame) as the frame reference of the
    model or run in `folder`."""
    from fmapjax.mesh import write_mesh

    with atomic_path(Path(folder) / FRAME_REFERENCE) as tmp:
        write_mesh(tmp, mesh)


def _frame_reference(folder: Path) -> Mesh | None:
    path = folder / FRAME_REFERENCE
    if not path.exists():
        return None
    from fmapjax.mesh import read_mesh

    return read_mesh(path)


def load(path=None, step: int | None = None) -> Model:
    """The shipped model (path None), a saved model folder, a shipped one by its name
    (`smal_cpu`, `faust_cpu_vertices`, ...: a folder of `fmapjax/pretrained/`), or a
    training run's checkpoint (latest unless `step`). Errors name the folder."""
    folder = SHIPPED if path is None else Path(path)
    label = "the shipped pretrained model" if path is None else str(path)
    if not folder.exists() and is_saved(SHIPPED.parent / folder):  # a shipped one by name
        folder = SHIPPED.parent / folder
    if is_saved(folder):
        if step is not None:
            raise InputError(f"{folder}: a saved model holds one step; a step does not apply")
        from fmapjax.train import load_saved

        return Model(*load_saved(folder), label, _frame_reference(folder))
    if path is None:
        raise InputError(f"{folder}: the shipped model is missing (params.msgpack, config.json)")
    from fmapjax.train import load_params

    return Model(*load_params(folder, step), label, _frame_reference(folder))
