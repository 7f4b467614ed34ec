"""The benchmark datasets as data: where their files are, their splits, their ground truth.

Layout (see the data README): `ROOT/NAME/off/*.off` meshes and `ROOT/NAME/corres/*.vts`
ground truth (1-based vertex of each shape for every reference point). The root comes
from `--data-root` or `$FMAPJAX_DATA`. Shapes are returned as stored; the training and
evaluation code normalises them (alignment, scale) as its config says.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from fmapjax.errors import DataError
from fmapjax.mesh import Mesh, read_mesh


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """A dataset's name, file pattern, splits (tuples of shape names) and its known frame:
    `up` is the stored up axis (the common frame's is +y)."""

    name: str
    pattern: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    up: str = "+y"
    n_reference_points: int | None = None


FAUST_R = DatasetSpec("FAUST_r", "tr_reg_*.off",
                      tuple(f"tr_reg_{i:03d}" for i in range(80)),
                      tuple(f"tr_reg_{i:03d}" for i in range(80, 100)), "+y", 5000)
# SCAPE_r is not available; SCAPE_a stands in, split 052–061 / 062–071 for unsupervised
# training (never reported as the paper's SCAPE_r protocol).
SCAPE_A = DatasetSpec("SCAPE_a", "mesh*.off",
                      tuple(f"mesh{i:03d}" for i in range(52, 62)),
                      tuple(f"mesh{i:03d}" for i in range(62, 72)), "+x", 12500)
SMAL_R = DatasetSpec("SMAL_r", "*.off", (), (), "+y", 3889)
DATASETS = {d.name: d for d in (FAUST_R, SCAPE_A, SMAL_R)}


def data_root(root: str | os.PathLike | None = None) -> Path:
    """`root`, else `$FMAPJAX_DATA`; an error names what was tried when it is missing."""
    root = root if root is not None else os.environ.get("FMAPJAX_DATA")
    if root is None:
        raise DataError("no data root: pass --data-root or set FMAPJAX_DATA")
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root is not a folder")
    return root


def spec(name: str) -> DatasetSpec:
    """A known dataset's spec, or a generic one for any other folder NAME/off/*.off
    (splits from NAME/train.txt and NAME/test.txt when present, else every shape)."""
    return DATASETS.get(name, DatasetSpec(name, "*.off", (), ()))


def _splits_from_files(root: Path, ds: DatasetSpec) -> DatasetSpec:
    """SMAL_r's splits come from its train.txt / test.txt."""
    if ds.train or ds.test:
        return ds
    lists = []
    for split in ("train", "test"):
        path = root / ds.name / f"{split}.txt"
        if not path.is_file():
            if ds.name in DATASETS:
                raise DataError(f"{path}: missing split file")
            return dataclasses.replace(ds, train=None, test=None)  # generic: every shape
        lists.append(tuple(Path(line.strip()).stem for line in path.read_text().split()
                           if line.strip()))
    return dataclasses.replace(ds, train=lists[0], test=lists[1])


def shape_names(name: str, split: str = "all", root=None) -> list[str]:
    """Sorted shape names of a dataset split ('train', 'test' or 'all')."""
    root = data_root(root)
    ds = _splits_from_files(root, spec(name))
    off = root / ds.name / "off"
    if not off.is_dir():
        raise DataError(f"{off}: missing mesh folder of {ds.name}")
    present = sorted(p.stem for p in off.glob(ds.pattern))
    if split == "all":
        return present
    if split not in ("train", "test"):
        raise DataError(f"split {split!r}: use 'train', 'test' or 'all'")
    wanted = {"train": ds.train, "test": ds.test}[split]
    if wanted is None:
        return present
    missing = sorted(set(wanted) - set(present))
    if missing:
        raise DataError(f"{off}: {len(missing)} shapes of the {split} split are missing, "
                        f"e.g. {missing[0]}.off")
    return sorted(wanted)


def mesh_path(name: str, shape: str, root=None) -> Path:
    return data_root(root) / name / "off" / f"{shape}.off"


def load_shape(name: str, shape: str, root=None) -> Mesh:
    return read_mesh(mesh_path(name, shape, root))


def load_vts(name: str, shape: str, n_vertices: int, root=None) -> np.ndarray:
    """(K,) 0-based ground-truth vertex of each reference point (the file is 1-based)."""
    path = data_root(root) / name / "corres" / f"{shape}.vts"
    try:
        vts = np.loadtxt(path, dtype=np.int64, ndmin=1)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: missing or malformed ground truth ({exc})") from None
    expected = spec(name).n_reference_points
    if expected is not None and vts.shape != (expected,):
        raise DataError(f"{path}: {vts.shape[0]} lines, expected {expected}")
    if vts.min() < 1 or vts.max() > n_vertices:
        raise DataError(f"{path}: indices must be 1..{n_vertices} (1-based), found "
                        f"{vts.min()}..{vts.max()}")
    return vts - 1
