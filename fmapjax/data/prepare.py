"""Shapes made ready for learning, and batches of sampled pairs.

`prepare` loads a dataset split, applies each shape's alignment, computes (or reads from
the cache) its eigenpairs on the unit-area shape, and keeps per shape: network input xyz
(aligned, centred, scaled to `net_area`), evecs_trans and evals. `sample_batch` draws pairs
and points; it is a pure function of (prepared data, seed, step), so a resumed run sees the
same batches as an uninterrupted one.
"""

from __future__ import annotations

import collections.abc
import dataclasses
from pathlib import Path

import numpy as np

from fmapjax import frames, geodesics
from fmapjax.config import DataConfig
from fmapjax.data import datasets
from fmapjax.errors import DataError, InputError
from fmapjax.mesh import (Mesh, center, face_areas, normalise, random_rotation,
                          rotation_matrix, scale_to_area, surface_barycentric)
from fmapjax.spectral import cached_eigenpairs


@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """One prepared shape: `mesh` aligned and at unit area (for geodesics and maps),
    xyz (n, 3) float32 network input, evecs (n, k), evecs_trans (k, n), evals (k,);
    for the supervised and geodesic losses only (`with_extras`): corres (K,) 0-based vertex
    of each of the dataset's reference points, dist (n, n) geodesic matrix of `mesh`
    (memory-mapped from the cache)."""

    name: str
    mesh: Mesh
    xyz: np.ndarray
    evecs: np.ndarray
    evecs_trans: np.ndarray
    evals: np.ndarray
    corres: np.ndarray | None = None
    dist: np.ndarray | None = None


ALIGNMENTS = Path(__file__).resolve().parent / "alignments"


def alignment_file(dataset: str) -> Path:
    """The shipped alignment file of a benchmark dataset: fmapjax/data/alignments/DATASET.json
    (package data, made by benchmarks/alignment.py from the meshes alone)."""
    return ALIGNMENTS / f"{dataset}.json"


def alignments_for(config: DataConfig, names: list[str], seed: int = 0) -> dict:
    """The rotation of every shape under `config.alignment`."""
    if config.alignment == "none":
        return {n: frames.IDENTITY for n in names}
    if config.alignment == "random":
        rng = np.random.default_rng(seed)
        return {n: frames.Alignment(random_rotation(rng), 0.0, "random") for n in names}
    if config.alignment.endswith(".json"):  # a user's own file (`fmapjax align --out`)
        path = Path(config.alignment)
    elif config.alignment == "file":
        path = alignment_file(config.dataset)
    else:
        raise DataError(f"data.alignment={config.alignment!r}: use 'file', a .json file, "
                        "'none' or 'random'")
    table = frames.load_alignments(path)
    missing = [n for n in names if n not in table]
    if missing:
        raise DataError(f"{path}: no alignment for shape {missing[0]!r} "
                        f"({len(missing)} missing); run benchmarks/alignment.py --write")
    return {n: table[n] for n in names}


def prepare_shape(name: str, mesh: Mesh, alignment: frames.Alignment, config: DataConfig,
                  cache_dir=None) -> Shape:
    """Align, normalise and decompose one mesh (`config.k` eigenpairs; cached in
    `cache_dir` if given)."""
    unit = normalise(frames.apply(mesh, alignment))
    # Decomposed as given, not as turned: the spectrum is the same, but a turn's rounding
    # can move an edge length across a step of `mesh_key`, and the cache would then miss.
    spec = cached_eigenpairs(normalise(mesh), config.k, cache_dir)
    evals = spec.evals if config.evals == "raw" else spec.evals / spec.evals[-1]
    xyz = scale_to_area(center(unit), config.net_area).vertices.astype(np.float32)
    return Shape(name, unit, xyz, spec.evecs, spec.evecs_trans, evals.astype(np.float32))


def frame_reference(config: DataConfig, root=None) -> Mesh:
    """The training shape `config.frame_reference` turned into the training frame,
    centred, at unit area: what a model trained under `config` keeps as its frame."""
    name = config.frame_reference
    names = datasets.shape_names(config.dataset, config.split, root)
    if name not in names:
        raise DataError(f"data.frame_reference={name!r}: not a shape of {config.dataset}'s "
                        f"{config.split} split")
    mesh = datasets.load_shape(config.dataset, name, root)
    return normalise(frames.apply(mesh, alignments_for(config, [name])[name]))


def turned(shape: Shape, rotation: np.ndarray) -> Shape:
    """`shape` rotated by `rotation` (3, 3) about its centroid (the origin), as
    `prepare_shape` with the rotation composed onto the alignment would give, without
    decomposing it again: the eigenpairs do not change under a rigid motion."""
    R = np.asarray(rotation, np.float64)
    mesh = shape.mesh.replace(vertices=shape.mesh.vertices @ R.T)
    xyz = (shape.xyz.astype(np.float64) @ R.T).astype(np.float32)
    return dataclasses.replace(shape, mesh=mesh, xyz=xyz)


def truncated(shape: Shape, k: int, evals: str = "raw") -> Shape:
    """`shape` with its first k eigenpairs, the eigenvalues as `prepare_shape` gives them
    for k (`evals` 'max': divided by the k-th): a shape prepared for inference (more
    eigenpairs, for ZoomOut) as training sees it."""
    ev = shape.evals[:k]
    if evals == "max":
        ev = ev / ev[-1]
    return dataclasses.replace(shape, evecs=shape.evecs[:, :k],
                               evecs_trans=shape.evecs_trans[:k], evals=ev.astype(np.float32))


def prepare(config: DataConfig, split: str | None = None, root=None, cache_dir=None,
            progress=None) -> list[Shape]:
    """Prepared shapes of `config.dataset`'s split (default `config.split`).
    `progress` wraps the iteration (e.g. tqdm) at the caller's edge."""
    names = datasets.shape_names(config.dataset, split or config.split, root)
    if not names:
        raise DataError(f"{config.dataset}: the {split or config.split} split is empty")
    rotations = alignments_for(config, names)
    it = progress(names) if progress else names
    return [prepare_shape(n, datasets.load_shape(config.dataset, n, root), rotations[n],
                          config, cache_dir) for n in it]


class ShapeStore(collections.abc.Sequence):
    """The prepared shapes of `names`, read from the cache as they are asked for, the last
    `keep` held in memory: a training set larger than memory (`data.stream`). Item i is
    what `prepare` (and `with_extras` for `extras`) gives for names[i]; each shape's
    spectrum must be in `cache_dir` already (`training_shapes` puts it there), so an item
    costs a mesh read and a cache read. `sample_batch` and `train.fit` take it as a list."""

    def __init__(self, config: DataConfig, names: list[str], rotations: dict, root,
                 cache_dir, extras=(), keep: int = 64):
        if cache_dir is None:
            raise InputError("data.stream reads the shapes from the cache: give a cache folder")
        self.config, self.names, self.rotations = config, list(names), rotations
        self.root, self.cache_dir, self.extras, self.keep = root, cache_dir, tuple(extras), keep
        self._held: collections.OrderedDict[str, Shape] = collections.OrderedDict()

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        name = self.names[i]
        shape = self._held.get(name)
        if shape is not None:
            self._held.move_to_end(name)
            return shape
        shape = prepare_shape(name, datasets.load_shape(self.config.dataset, name, self.root),
                              self.rotations[name], self.config, self.cache_dir)
        if self.extras:
            shape = with_extras([shape], self.extras, self.config.dataset, self.root,
                                self.cache_dir)[0]
        self._held[name] = shape
        while len(self._held) > self.keep:
            self._held.popitem(last=False)
        return shape


def training_shapes(config: DataConfig, extras=(), root=None, cache_dir=None, progress=None):
    """The training shapes of `config` (its split) with `extras` (`with_extras`): a list
    in memory, or with `config.stream` a `ShapeStore` over them once each spectrum is in
    the cache (computed here where missing). `progress(iterable, desc)` wraps the passes
    over the shapes."""
    wrap = progress or (lambda it, desc: it)
    if not config.stream:
        shapes = prepare(config, None, root, cache_dir, lambda it: wrap(it, "preparing"))
        if not extras:
            return shapes
        return with_extras(shapes, extras, config.dataset, root, cache_dir,
                           lambda it: wrap(it, "+".join(extras)))
    names = datasets.shape_names(config.dataset, config.split, root)
    if not names:
        raise DataError(f"{config.dataset}: the {config.split} split is empty")
    rotations = alignments_for(config, names)
    store = ShapeStore(config, names, rotations, root, cache_dir, extras, keep=0)
    for i in wrap(range(len(store)), "preparing"):
        store[i]  # into the cache (with any geodesic matrix), none kept
    store.keep = 64
    return store


EXTRAS = ("geodesics", "fmap_gt")


def with_extras(shapes: list[Shape], extras, dataset: str, root=None, cache_dir=None,
                progress=None) -> list[Shape]:
    """`shapes` of `dataset` with what `extras` (`LossWeights.extras`) asks for: 'fmap_gt'
    reads each shape's ground truth (`datasets.load_vts`) into `corres`; 'geodesics' reads
    (or computes into `cache_dir`) its geodesic matrix into `dist`, memory-mapped so that a
    batch reads only its points' rows (`geodesics.distance_matrix`; ~100 MB a 5k shape on
    disk, none held in RAM)."""
    unknown = set(extras) - set(EXTRAS)
    if unknown:
        raise InputError(f"extras {sorted(unknown)}: use any of {', '.join(EXTRAS)}")
    if "geodesics" in extras and cache_dir is None:
        raise InputError("the geodesic loss needs a cache folder for the geodesic matrices")
    out = []
    for s in (progress(shapes) if progress else shapes):
        if "fmap_gt" in extras:
            s = dataclasses.replace(s, corres=datasets.load_vts(
                dataset, s.name, s.mesh.n_vertices, root, s.mesh.kept))
        if "geodesics" in extras:
            s = dataclasses.replace(s, dist=geodesics.distance_matrix(s.mesh,
                                                                      cache_dir=cache_dir))
        out.append(s)
    return out


def gt_fmap(shape1: Shape, shape2: Shape) -> np.ndarray:
    """(k, k) float32 ground-truth C12 = argmin ‖Φ2[c2] C − Φ1[c1]‖² over the shapes'
    reference points (`corres`): the functional map of the known correspondence, in
    their first k eigenfunctions (GeomFmaps' target)."""
    C, *_ = np.linalg.lstsq(shape2.evecs[shape2.corres], shape1.evecs[shape1.corres],
                            rcond=None)
    return C.astype(np.float32)


def distance_block(dist: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(N, N) float32 geodesic distances among vertices `idx` (N,), read row by row from
    a (memory-mapped) (n, n) matrix `dist`, each row once."""
    rows, inverse = np.unique(idx, return_inverse=True)
    block = np.asarray(dist[rows], np.float32)[:, rows]
    return block[np.ix_(inverse, inverse)]


def sample_points(rng: np.random.Generator, shape: Shape, n_points: int) -> np.ndarray:
    """(n_points,) random vertex indices of `shape` (with replacement only if it has fewer)."""
    n = shape.xyz.shape[0]
    return rng.choice(n, n_points, replace=n < n_points)


def subsample(shape: Shape, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3), evecs_trans (k, N)) of the vertices `idx` (N,), the basis's columns
    rescaled by n / N so that projections of sampled features keep their size."""
    n = shape.xyz.shape[0]
    return shape.xyz[idx], shape.evecs_trans[:, idx] * (n / len(idx))


POINTS = ("vertices", "surface")


def draw(rng: np.random.Generator, shape: Shape, n_points: int,
         points: str = "vertices") -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3), evecs_trans (k, N)) of N = n_points random points of `shape`, such that
    evecs_trans @ f estimates the projection evecs_trans @ f of a function f on the shape.

    points='vertices': random vertices (`subsample`), weighted by their mass; the network
    then sees the vertex list, dense where the triangulation is. 'surface': points drawn
    uniformly by area (`mesh.surface_barycentric`), the basis interpolated in their
    triangles, each of weight area / N; the network sees the surface alone, whatever its
    triangulation."""
    if points == "vertices":
        return subsample(shape, sample_points(rng, shape, n_points))
    if points != "surface":
        raise InputError(f"points={points!r}: use one of {', '.join(POINTS)}")
    faces = shape.mesh.faces
    face, bary = surface_barycentric(shape.mesh.vertices, faces, n_points, rng)
    corners = faces[face]  # (N, 3)
    xyz = np.einsum("pc,pcd->pd", bary, shape.xyz[corners].astype(np.float64))
    evecs = np.einsum("pc,pck->pk", bary, shape.evecs[corners])
    area = float(face_areas(shape.mesh.vertices, faces).sum())
    return xyz.astype(np.float32), (evecs.T * (area / n_points)).astype(np.float32)


def sample_batch(shapes: list[Shape], batch: int, n_points: int, seed: int, step: int,
                 yaw_jitter: float = 0.0, points: str = "vertices", extras=()) -> dict:
    """B random pairs (i ≠ j) with n_points random points each (`draw`: vertices or points
    on the surface), as the train step wants: xyz1/2 (B, N, 3), evecs_trans1/2 (B, k, N),
    evals1/2 (B, k). `extras` (shapes from `with_extras`) adds, for 'geodesics' (vertices
    only): evecs1/2 (B, N, k), the sampled rows of the eigenfunctions, and dist1/2
    (B, N, N), the geodesic distances among the sampled vertices; for 'fmap_gt':
    C12_gt, C21_gt (B, k, k) (`gt_fmap`). The pairs and points drawn do not depend on
    `extras`.

    yaw_jitter > 0: each sampled shape is turned about up (+y, through its centroid) by its
    own uniform random angle in [−yaw_jitter, yaw_jitter] degrees, so that training meets
    the frame errors of automatic alignment. The angles come from a stream of their own,
    so pairs and points do not depend on yaw_jitter (0, the paper: no turn)."""
    if not 0 <= yaw_jitter <= 180:  # also rejects NaN
        raise InputError(f"data.yaw_jitter={yaw_jitter}: use degrees in [0, 180]")
    if points not in POINTS:
        raise InputError(f"data.points={points!r}: use one of {', '.join(POINTS)}")
    if "geodesics" in extras and points != "vertices":
        raise InputError("the geodesic loss (loss.unsup_fmnet) needs data.points = 'vertices'")
    rng = np.random.default_rng([seed, step])
    yaw_rng = np.random.default_rng([seed, step, 1])
    out = {}
    for _ in range(batch):
        i, j = rng.choice(len(shapes), 2, replace=False)
        pair = {}
        for tag, s in (("1", shapes[i]), ("2", shapes[j])):
            if "geodesics" in extras:  # the draws of draw(..., 'vertices'), keeping idx
                idx = sample_points(rng, s, n_points)
                xyz, pair["evecs_trans" + tag] = subsample(s, idx)
                pair["evecs" + tag] = s.evecs[idx]
                pair["dist" + tag] = distance_block(s.dist, idx)
            else:
                xyz, pair["evecs_trans" + tag] = draw(rng, s, n_points, points)
            if yaw_jitter > 0:
                xyz = xyz @ rotation_matrix("y", yaw_rng.uniform(-yaw_jitter, yaw_jitter)).T
            pair["xyz" + tag] = xyz
            pair["evals" + tag] = s.evals
        if "fmap_gt" in extras:
            pair["C12_gt"] = gt_fmap(shapes[i], shapes[j])
            pair["C21_gt"] = gt_fmap(shapes[j], shapes[i])
        for key, value in pair.items():
            out.setdefault(key, []).append(value)
    return {key: np.stack(v).astype(np.float32) for key, v in out.items()}


# --------------------------------------------------------------------------------------
# Partial shapes (`fmapjax.partial`)


@dataclasses.dataclass(frozen=True, eq=False)
class PartialPair:
    """A partial shape prepared against its full shape: both `Shape`s at the full shape's
    scale (the full one at unit area; `partial.mesh` keeps the area it has there), each
    network input centred on its own centroid; rank: `partial.rank` of the pair."""

    full: Shape
    partial: Shape
    rank: int


def prepare_partial(full_name: str, full_mesh: Mesh, name: str, mesh: Mesh, config: DataConfig,
                    rank_cap: int, alignment: frames.Alignment = frames.IDENTITY,
                    cache_dir=None, area_tolerance: float = 0.05,
                    rank_k: int | None = None) -> PartialPair:
    """A partial shape `mesh` and its full shape `full_mesh`, in the same units and frame:
    both turned by `alignment` and scaled by the one factor that takes the full shape to
    unit area, each decomposed (`config.k` eigenpairs, cached in `cache_dir`); the rank
    against the first `rank_k` (default `config.k`) full eigenvalues. `InputError` names
    `name` when it has more area than the full shape (beyond `area_tolerance`) or its rank
    is below 2 (`partial.rank`)."""
    from fmapjax import partial
    from fmapjax.mesh import area

    full = prepare_shape(full_name, full_mesh, alignment, config, cache_dir)
    moved = frames.apply(mesh, alignment)
    unit = center(moved.replace(vertices=moved.vertices / np.sqrt(area(full_mesh))))
    share = area(unit)
    if share > 1 + area_tolerance:
        raise InputError(f"{name}: a partial shape with {share:.2f}× the full shape's area; "
                         "give the full shape first and both in the same units")
    spec = cached_eigenpairs(unit, config.k, cache_dir)
    full_evals = cached_eigenpairs(normalise(full_mesh), config.k, cache_dir).evals
    try:
        r = partial.rank(spec.evals, full_evals[:rank_k or config.k], rank_cap)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    evals = spec.evals if config.evals == "raw" else spec.evals / full_evals[-1]
    xyz = (unit.vertices * np.sqrt(config.net_area)).astype(np.float32)
    return PartialPair(full, Shape(name, unit, xyz, spec.evecs, spec.evecs_trans,
                                   evals.astype(np.float32)), r)


def prepare_shrec16(config: DataConfig, kinds, split: str, seed: int = 0,
                    test_share: float = 1 / 3, val_share: float = 0.0, rank_cap: int = 40,
                    root=None, cache_dir=None, progress=None,
                    rank_k: int | None = None) -> list[PartialPair]:
    """Every SHREC'16 partial shape of `kinds` in `split` (`datasets.shrec16_names`) with
    its class's null shape, in the files' frames (the paper's: the classes do not share an
    up axis, docs/RESULTS.md)."""
    names = [n for kind in kinds for n in datasets.shrec16_names(kind, split, seed, test_share,
                                                                root, val_share)]
    if not names:
        raise DataError(f"SHREC'16 {'+'.join(kinds)}: the {split} split is empty")
    nulls = {}
    out = []
    for n in (progress(names) if progress else names):
        cls = datasets.shrec16_class(n)
        if cls not in nulls:
            nulls[cls] = datasets.load_shrec16(f"null_{cls}", root)
        out.append(prepare_partial(f"null_{cls}", nulls[cls], n, datasets.load_shrec16(n, root),
                                   config, rank_cap, cache_dir=cache_dir, rank_k=rank_k))
    return out


def sample_partial_batch(pairs: list[PartialPair], batch: int, n_points: int, seed: int,
                         step: int, rank_cap: int, points: str = "vertices",
                         rotation_jitter: float = 0.0) -> dict:
    """B random partial pairs with n_points random points on each shape (`draw`), as the
    partial train step wants: xyz1 (full) / xyz2 (partial) (B, N, 3), evecs_trans1 (B, k, N),
    evecs_trans2 (B, rank_cap, N) (rows past a pair's rank are kept; `partial.rank_mask`
    drops them), evals1 (B, k), evals2 (B, rank_cap), rank (B,) int32. A pure function of
    (pairs, seed, step).

    rotation_jitter > 0: each partial shape is turned about a random axis through its
    centroid by a uniform random angle in [0, rotation_jitter] degrees (the full shape is
    not), so that the network meets the frame errors of partial scans. The turns come from
    a stream of their own: pairs and points do not depend on rotation_jitter."""
    if not 0 <= rotation_jitter <= 180:  # also rejects NaN
        raise InputError(f"partial.rotation_jitter={rotation_jitter}: use degrees in [0, 180]")
    rng = np.random.default_rng([seed, step])
    turn_rng = np.random.default_rng([seed, step, 1])
    out = {key: [] for key in ("xyz1", "xyz2", "evecs_trans1", "evecs_trans2", "evals1",
                               "evals2")}
    ranks = []
    for i in rng.choice(len(pairs), batch, replace=len(pairs) < batch):
        pair = pairs[i]
        for tag, s in (("1", pair.full), ("2", pair.partial)):
            xyz, evecs_trans = draw(rng, s, n_points, points)
            if tag == "2" and rotation_jitter > 0:
                axis = turn_rng.normal(size=3)
                R = rotation_matrix(axis / np.linalg.norm(axis),
                                    turn_rng.uniform(0.0, rotation_jitter))
                mid = xyz.mean(0)
                xyz = ((xyz - mid) @ R.T + mid).astype(np.float32)
            out["xyz" + tag].append(xyz)
            out["evecs_trans" + tag].append(evecs_trans[:rank_cap] if tag == "2" else evecs_trans)
        out["evals1"].append(pair.full.evals)
        out["evals2"].append(pair.partial.evals[:rank_cap])
        ranks.append(pair.rank)
    batch_arrays = {key: np.stack(v).astype(np.float32) for key, v in out.items()}
    return {**batch_arrays, "rank": np.asarray(ranks, np.int32)}
