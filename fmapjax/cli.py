"""The `fmapjax` command: `demo`, `match`.

Heavy modules (jax, libigl) load inside each command, so `fmapjax --help` stays instant.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fmapjax import __version__
from fmapjax.errors import FmapjaxError


def _demo(args) -> int:
    import numpy as np

    from fmapjax import evaluate, geodesics
    from fmapjax.data import synthetic
    from fmapjax.mesh import area, normalise
    from fmapjax.pipeline import AxiomaticConfig, match_axiomatic

    print("fmapjax demo: matching two generated limbs (two poses, different triangulations)")
    s1 = synthetic.limb(args.vertices, angle=0.0, seed=1)
    s2 = synthetic.limb(args.vertices + 150, angle=50.0, seed=2)
    gt_21 = synthetic.ground_truth_p2p(s1, s2)
    t0 = time.perf_counter()
    match = match_axiomatic(s1.mesh, s2.mesh, AxiomaticConfig(), cache_dir=args.cache_dir)
    wall = time.perf_counter() - t0
    m1 = normalise(s1.mesh)
    dist1 = geodesics.distances(m1, np.unique(gt_21))
    full = np.zeros((m1.n_vertices, m1.n_vertices), np.float32)
    full[np.unique(gt_21)] = dist1
    corr2 = np.arange(s2.mesh.n_vertices)
    sa = np.sqrt(area(m1))
    before = evaluate.geodesic_errors(match.p2p_21, gt_21, corr2, full, sa).mean()
    after = evaluate.geodesic_errors(match.p2p_21_zo, gt_21, corr2, full, sa).mean()
    print(f"  shapes: {s1.mesh.n_vertices} and {s2.mesh.n_vertices} vertices")
    print(f"  mean geodesic error x100: {before:.2f} before ZoomOut, {after:.2f} after")
    print(f"  time: {wall:.1f} s (" + ", ".join(f"{k} {v:.2f} s" for k, v in
                                               match.seconds.items()) + ")")
    return 0


def _write_map(prefix: Path, p2p_file) -> list[Path]:
    """Write PREFIX.txt (1-based) and PREFIX.npy (0-based) atomically."""
    import os

    import numpy as np

    prefix.parent.mkdir(parents=True, exist_ok=True)
    txt, npy = prefix.with_name(prefix.name + ".txt"), prefix.with_name(prefix.name + ".npy")
    for path, write in ((txt, lambda f: np.savetxt(f, p2p_file + 1, fmt="%d")),
                        (npy, lambda f: np.save(f, p2p_file))):
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    return [txt, npy]


def to_file_indices(p2p_21, mesh1, mesh2):
    """Map a p2p_21 on validated meshes back to the rows of their files: one entry per
    vertex of mesh2's file (a dropped, unreferenced vertex takes its nearest kept vertex's
    match), each a row of mesh1's file."""
    import numpy as np
    from scipy.spatial import cKDTree

    out = np.asarray(p2p_21, dtype=np.int64)
    if mesh1.kept is not None:
        out = mesh1.kept[out]
    if mesh2.kept is not None:
        import igl

        all_v, _ = igl.read_triangle_mesh(mesh2.name)
        nearest = cKDTree(mesh2.vertices).query(all_v)[1]
        out = out[nearest]
    return out


def _match(args) -> int:
    from fmapjax.mesh import read_mesh
    from fmapjax.pipeline import AxiomaticConfig, match_axiomatic

    src, tgt = read_mesh(args.src), read_mesh(args.tgt)
    t0 = time.perf_counter()
    if args.method != "axiomatic":
        raise FmapjaxError(f"--method {args.method}: only 'axiomatic' is available")
    match = match_axiomatic(src, tgt, AxiomaticConfig(), refine=not args.no_zoomout,
                            cache_dir=args.cache_dir)
    wall = time.perf_counter() - t0
    written = _write_map(Path(args.out), to_file_indices(match.best, src, tgt))
    print(f"matched {tgt.n_vertices} vertices of {args.tgt} to {args.src} in {wall:.2f} s ("
          + ", ".join(f"{k} {v:.2f} s" for k, v in match.seconds.items()) + ")")
    for p in written:
        print(f"  wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fmapjax", description="Deep functional maps in JAX: "
                                "non-rigid 3D shape correspondence.")
    p.add_argument("--version", action="version", version=f"fmapjax {__version__}")
    p.add_argument("--cache-dir", default=None,
                   help="where spectra and geodesics are cached (default $FMAPJAX_CACHE "
                        "or ~/.cache/fmapjax)")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="match two generated shapes and print the measured error")
    d.add_argument("--vertices", type=int, default=3000)
    d.set_defaults(run=_demo)

    m = sub.add_parser("match", help="match two meshes: writes PREFIX.txt (1-based, one line "
                                     "per vertex of TGT) and PREFIX.npy (0-based)")
    m.add_argument("src", help="source mesh (.off/.obj/.ply): the matched-to shape")
    m.add_argument("tgt", help="target mesh: one output line per vertex")
    m.add_argument("--out", required=True, help="output prefix")
    m.add_argument("--method", default="axiomatic", choices=["axiomatic"])
    m.add_argument("--no-zoomout", action="store_true", help="skip ZoomOut refinement")
    m.set_defaults(run=_match)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except FmapjaxError as exc:
        print(f"fmapjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
