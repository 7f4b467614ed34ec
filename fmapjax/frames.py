"""Rigid frames: the rotation that puts a shape in the common frame (up +y, facing +z),
rigid fits, and alignment files. NumPy only, low in the package so that data
preparation and the estimators in `align` share one type.

`Alignment` carries the rotation, a confidence in [0, 1] and how it was obtained; applying
one rotates about the area-weighted centroid and leaves the centroid in place.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from fmapjax.errors import DataError
from fmapjax.files import atomic_write_text
from fmapjax.mesh import Mesh, centroid

HALF_TURN = np.diag([-1.0, 1.0, -1.0])  # 180° about the up axis (+y)


@dataclasses.dataclass(frozen=True, eq=False)
class Alignment:
    """rotation (3, 3): x ↦ R (x − c) + c puts the shape in the common frame; confidence in
    [0, 1], on the scale of the estimator that set it (each in `align` states its own: a
    vote's clarity, an energy ratio, a disagreement ratio), so comparable only between
    alignments of one method; method: how the rotation was obtained ('geometric',
    'reference:NAME', 'learned:NAME', 'manual', 'identity', ...)."""

    rotation: np.ndarray
    confidence: float
    method: str

    def to_json(self) -> dict:
        return {"rotation": np.round(self.rotation, 8).tolist(),
                "confidence": round(float(self.confidence), 4), "method": self.method}

    @staticmethod
    def from_json(entry: dict, where: str = "") -> "Alignment":
        try:
            r = np.asarray(entry["rotation"], dtype=np.float64)
            conf, method = float(entry["confidence"]), str(entry["method"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{where}: malformed alignment entry ({exc!r})") from None
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-5) \
                or np.linalg.det(r) < 0:
            raise DataError(f"{where}: 'rotation' is not a 3×3 rotation matrix")
        return Alignment(r, conf, method)


IDENTITY = Alignment(np.eye(3), 1.0, "identity")


def apply(mesh: Mesh, alignment: Alignment) -> Mesh:
    """Rotate `mesh` about its centroid by the alignment's rotation."""
    c = centroid(mesh)
    return mesh.replace(vertices=(mesh.vertices - c) @ alignment.rotation.T + c)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """(3, 3) rotation (det +1) nearest to M (3, 3) in the Frobenius norm."""
    u, _, vt = np.linalg.svd(M)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) rotation R minimising Σ w |R (src − c_s) − (dst − c_d)|² (no reflection);
    src, dst (n, 3), weights (n,) or None (equal)."""
    w = np.ones(len(src)) if weights is None else weights
    w = w / w.sum()
    a = src - (w[:, None] * src).sum(0)
    b = dst - (w[:, None] * dst).sum(0)
    return nearest_rotation((w[:, None] * b).T @ a)


def rotation_angle(R: np.ndarray) -> float:
    """Angle in degrees of a rotation matrix."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def save_alignments(path: str | os.PathLike, alignments: dict[str, Alignment],
                    meta: dict | None = None) -> None:
    """Write {shape name: Alignment} as JSON, atomically (`meta`: how they were made)."""
    doc = {"meta": meta or {}, "shapes": {k: a.to_json() for k, a in sorted(alignments.items())}}
    atomic_write_text(path, json.dumps(doc, indent=1))


def load_alignments(path: str | os.PathLike) -> dict[str, Alignment]:
    """Read a file written by `save_alignments`; errors name the file and the shape."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        shapes = doc["shapes"]
    except FileNotFoundError:
        raise DataError(f"{path}: no such alignment file") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DataError(f"{path}: not an alignment file ({exc!r})") from None
    return {name: Alignment.from_json(e, f"{path}: shape {name!r}") for name, e in shapes.items()}
