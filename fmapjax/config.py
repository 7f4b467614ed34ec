"""Experiment configs as data: TOML files mapped onto frozen dataclasses.

The lowest floor of the package: plain dataclasses, no JAX, so reading a config is instant.

Defaults are the paper's (Adam 1e-4, 8 pairs, 3000 points, k = 30, 10000 steps,
L = E1 + E2 + 0.001 E3 on raw eigenvalues). Any field can be overridden by a dotted
assignment: `--set train.steps=2000 --set loss.laplacian=1.0`.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path

from fmapjax.errors import InputError


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the paper's unsupervised loss L = w1 E1 + w2 E2 + w3 E3 (defaults: the
    paper's 1, 1, 0.001; `losses.fmap_loss`). Set a weight to 0 to switch its term off
    (the ablations). The other losses of the paper's loss table are added with their own
    weights (default 0: off; `losses.pair_loss`): `unsup_fmnet`, Unsup-FMNet's geodesic
    distortion (needs the training shapes' geodesic matrices), and `supervised`,
    GeomFmaps' ‖C − C_gt‖² (needs their ground-truth correspondences)."""

    bijectivity: float = 1.0
    orthogonality: float = 1.0
    laplacian: float = 1e-3
    unsup_fmnet: float = 0.0
    supervised: float = 0.0

    def extras(self) -> tuple[str, ...]:
        """What a training batch must carry beyond points and bases for these weights
        (`prepare.sample_batch`): 'geodesics' for unsup_fmnet, 'fmap_gt' for supervised."""
        return tuple(name for name, w in (("geodesics", self.unsup_fmnet),
                                          ("fmap_gt", self.supervised)) if w)


@dataclasses.dataclass(frozen=True)
class PointNet2Config:
    """The feature extractor's hyper-parameters (`nets.pointnet2.PointNet2`; defaults: the
    authors' network). norm: 'affine' | 'batch' | 'none'."""

    npoint: tuple = (1024, 256, 64, 16)
    radius: tuple = (0.1, 0.2, 0.4, 0.8)
    nsample: tuple = (32, 32, 32, 32)
    sa_mlp: tuple = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
    fp_mlp: tuple = ((256, 256), (256, 256), (256, 128), (128, 128, 128))
    out_dim: int = 128
    norm: str = "affine"
    random_start: bool = False


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """dataset: a name under the data root (FAUST_r, SCAPE_a, SMAL_r, or any folder with
    off/ and optional corres/, train.txt, test.txt); split for training; k eigenpairs;
    n_points sampled per shape per step; alignment: 'file' (the shipped fmapjax/data/alignments/NAME.json),
    a path to such a .json file (e.g. from `fmapjax align`; relative to the working folder),
    'none' (as stored), or 'random' (a seeded random rotation per shape: the ablation);
    net_area: the area shapes are scaled to before the network (0.5 ≈ a height-1 human,
    the scale the default radii expect); evals: 'raw' (of the unit-area shape) or 'max'
    (divided by the largest of the k); yaw_jitter: degrees of random turn about up per
    sampled shape in training (`prepare.sample_batch`; 0, the paper: none); points: what the
    network sees in training, 'vertices' (random vertices, the paper) or 'surface' (random
    points by area, `prepare.draw`: blind to the triangulation); stream: read the training
    shapes from the cache as batches need them (`prepare.ShapeStore`), for a training set
    larger than memory (false: all held in memory); frame_reference: a training shape saved
    with the run in its training frame (`model.FRAME_REFERENCE`), which `fmapjax match`
    aligns SRC to: for classes the human rules do not fit ('', the default: SRC by
    `align.geometric_rotation`, up the longest axis, and the toe vote)."""

    dataset: str = "FAUST_r"
    split: str = "train"
    k: int = 30
    n_points: int = 3000
    alignment: str = "file"
    net_area: float = 0.5
    evals: str = "raw"
    yaw_jitter: float = 0.0
    points: str = "vertices"
    stream: bool = False
    frame_reference: str = ""


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """steps, batch (pairs per step), lr, seed; checkpoint_every / log_every in steps;
    keep_checkpoints: how many to keep (0: all, for error-versus-steps curves); solver /
    alpha: the fmap layer in the loss, `fmap.solve_penalised`'s mask ('none': the paper's
    plain lstsq; 'resolvent' or 'laplacian': the regularised layer) and weight; devices:
    how many devices the batch is split over (data parallel, `train.data_mesh`; 1: one);
    init: a saved model or run folder (relative to the working directory) whose network
    parameters start a new run (fine-tuning; '' the default: a seeded random start), with a
    fresh optimiser; a resumed run takes its checkpoint instead."""

    steps: int = 10000
    batch: int = 8
    lr: float = 1e-4
    seed: int = 0
    checkpoint_every: int = 200
    log_every: int = 10
    keep_checkpoints: int = 2
    solver: str = "none"
    alpha: float = 1.0
    devices: int = 1
    init: str = ""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Inference settings for evaluation and matching: the network's input, `points`:
    'vertices' (every vertex, features averaged over `orders` random vertex orders,
    `nets.pointnet2.learned_features`) or 'surface' (`surface_points` points drawn by area,
    `orders` draws, `nets.pointnet2.surface_features`); the fmap solved with penalty `mask`
    ('resolvent', 'laplacian' or 'none' = the training lstsq) of relative weight `alpha`
    (`pipeline.match_features`, and for partial models `pipeline.match_partial`, whose
    best weight is far larger: 1000 for the shipped one); ZoomOut from k to `zoomout_k`
    in steps of `zoomout_step` (an int, or legs [[k1, s1], [k2, s2], ...]:
    `zoomout.sizes`), the steps between `zoomout_samples` vertices spread over each shape
    and only the last map over all (0: every step over all; `zoomout.zoomout`), then
    `bijective_steps` of `zoomout.bijective` with the map solved the other way from the
    same features, between the same samples and one last step over all (0: none; full
    shapes only). Partial models only, `frame_angles`: degrees
    of the turns about x, y and z that
    `pipeline.search_partial_frame` tries on the partial shape's network input, keeping the
    frame whose refined map is least distorted (empty: the input as it is); `frame_any`:
    before those, the 24 turns that take the axes onto axes (`pipeline.axis_turns`), for an
    input in an unknown frame, the turns of `frame_angles` then tried about the one kept."""

    points: str = "vertices"
    surface_points: int = 3000
    orders: int = 4
    mask: str = "resolvent"
    alpha: float = 1.0
    zoomout_k: int = 110
    zoomout_step: int | tuple = 5
    zoomout_samples: int = 2000
    bijective_steps: int = 0
    frame_angles: tuple = ()
    frame_any: bool = False


@dataclasses.dataclass(frozen=True)
class AxiomaticConfig:
    """Settings of the axiomatic pipeline (pyFM Quickstart's where they exist).

    k: size of the fitted map; k_descr: eigenpairs behind the WKS; n_descr energies, every
    `descr_step`-th kept. The fit minimises w_descr (descriptor preservation) + w_lap
    (Laplacian penalty with `mask`, 'resolvent' or 'laplacian') + w_dcomm (commutativity
    with the descriptors' multiplication operators) + w_orient (with their orientation
    operators), each term divided by its scale at C = 0 or C = I so the weights are
    relative. ZoomOut from k to `zoomout_k` in steps of `zoomout_step`, the steps between
    `zoomout_samples` vertices spread over each shape (0: all; `zoomout.zoomout`), then
    `bijective_steps` of `zoomout.bijective` with the map fitted the other way, between the
    same samples (0: none).
    """

    k: int = 30
    k_descr: int = 128
    n_descr: int = 100
    descr_step: int = 2
    w_descr: float = 1.0
    w_lap: float = 0.1
    w_dcomm: float = 1.0
    w_orient: float = 1.0
    mask: str = "resolvent"
    zoomout_k: int = 110
    zoomout_step: int = 5
    zoomout_samples: int = 2000
    bijective_steps: int = 0

    @property
    def k_spectrum(self) -> int:
        return max(self.k, self.k_descr, self.zoomout_k)


@dataclasses.dataclass(frozen=True)
class PartialConfig:
    """Partial-to-full training (`task = "partial"`, the paper's §3.4; `fmapjax.partial`):
    the SHREC'16 subsets trained on together (`kinds`), the seeded split (`seed`; a
    `test_share` of each class in test, a `val_share` of the rest kept out of training to
    choose the iteration), the rank cap of `partial.rank` (the paper's 40), and the loss's
    solve, norm and orthogonality weight (`losses.partial_loss`: ridge 0, relative false,
    orthogonality 0 are the paper's; alpha > 0: X solved through the resolvent mask at
    that weight, as inference solves it, instead of `ridge`'s least squares);
    rotation_jitter: degrees of random turn of each training partial shape
    (`prepare.sample_partial_batch`; 0, the paper: none). `data.k` is the full shape's
    basis (the paper's 60)."""

    kinds: tuple = ("cuts", "holes")
    seed: int = 0
    test_share: float = 1 / 3
    val_share: float = 0.15
    rank_cap: int = 40
    ridge: float = 0.0
    relative: bool = False
    orthogonality: float = 0.0
    rotation_jitter: float = 0.0
    alpha: float = 0.0


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """task: 'full' (full-to-full, the paper's main pipeline) or 'partial' (a partial shape
    into a full one, with `partial`'s settings)."""

    name: str = "experiment"
    task: str = "full"
    data: DataConfig = DataConfig()
    train: OptimConfig = OptimConfig()
    loss: LossWeights = LossWeights()
    net: PointNet2Config = PointNet2Config()
    eval: EvalConfig = EvalConfig()
    partial: PartialConfig = PartialConfig()

    @property
    def k_spectrum(self) -> int:
        """Eigenpairs a shape needs at inference: the fitted map's k and ZoomOut's."""
        return max(self.data.k, self.eval.zoomout_k)

    def inference_data(self) -> DataConfig:
        """`data` with k = `k_spectrum`: how shapes are prepared for matching."""
        return dataclasses.replace(self.data, k=self.k_spectrum)


def _coerce(cls, value, where: str):
    """Build dataclass `cls` (or a plain field type) from TOML data, naming bad keys."""
    if dataclasses.is_dataclass(cls):
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a table")
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(value) - names
        if unknown:
            raise InputError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
        return cls(**{k: _coerce(hints[k], v, f"{where}.{k}") for k, v in value.items()})
    origin = typing.get_origin(cls) or cls
    if origin is types.UnionType:  # the first type the value is
        for arm in typing.get_args(cls):
            try:
                return _coerce(arm, value, where)
            except InputError:
                pass
        raise InputError(f"{where}: expected {cls}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {value!r}")
        return tuple(tuple(x) if isinstance(x, list) else x for x in value)
    if origin is float and isinstance(value, int):
        return float(value)
    if origin in (int, float, str, bool) and not isinstance(value, origin):
        raise InputError(f"{where}: expected {origin.__name__}, got {value!r}")
    return value


def to_dict(config) -> dict:
    return dataclasses.asdict(config)


def from_dict(data: dict, where: str = "config") -> ExperimentConfig:
    return _coerce(ExperimentConfig, data, where)


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply 'a.b=value' assignments (values in TOML syntax) to a nested dict."""
    for item in overrides:
        if "=" not in item:
            raise InputError(f"--set {item!r}: expected section.field=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _parse_value(text.strip())
    return data


def read_toml(path: str | Path, kind: str = "config file") -> dict:
    """The TOML file at `path` as a dict; a missing or invalid file is an `InputError`
    naming it (`kind`: what it is, for the message)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such {kind}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML ({exc})") from None


def load(path: str | Path | None, overrides: list[str] = ()) -> ExperimentConfig:
    """Read a TOML config (None: the defaults) and apply overrides."""
    data = {} if path is None else read_toml(path)
    return from_dict(apply_overrides(data, list(overrides)), str(path or "config"))
