"""Automatic per-shape alignment vs the rotation the ground truth implies.

    python benchmarks/alignment.py [--datasets FAUST_r SCAPE_a SMAL_r] [--write]

Alignments are produced from meshes alone (`fmapjax.align`); the ground truth (.vts) is
read here only to measure them: for shapes i and the dataset's reference shape r, Kabsch on
corresponding points gives the rotation between them, and the error of shape i is the
angle of the residual rotation between aligned i and aligned r. The absolute frame of the
reference is checked against the stored up axis. --write saves the alignments as
fmapjax/data/alignments/NAME.json. Also: the same on randomly rotated copies (seeded, any
rotation in SO(3)) of every shape, to show the method does not depend on the input frame;
and with --cross-check, whether a dataset's file agrees with FAUST_r's frame (no ground
truth: see the option's help).
"""
import argparse
import json
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--datasets", nargs="+", default=["FAUST_r", "SCAPE_a", "SMAL_r"])
ap.add_argument("--write", action="store_true")
ap.add_argument("--rotated", action="store_true", help="also align randomly rotated copies")
ap.add_argument("--consensus", type=int, default=0, metavar="K",
                help="second pass: each shape against K other shapes aligned by the first pass "
                     "(and the reference), combined by rotation consensus")
ap.add_argument("--from-file", action="store_true",
                help="take the first pass from fmapjax/data/alignments/NAME.json")
ap.add_argument("--learned", action="store_true",
                help="last pass: refine each shape with the model (--model; align.learned_rotation) "
                     "against the dataset's reference")
ap.add_argument("--learned-consensus", type=int, default=0, metavar="K",
                help="last pass: each shape against the K other shapes aligned most confidently "
                     "so far, by the axiomatic fit + learned pass, scored by the learned energy "
                     "(align.learned_consensus_rotation)")
ap.add_argument("--agreement", type=int, default=0, metavar="K",
                help="after the rest: check each shape against the K other shapes aligned most "
                     "confidently so far, turning it about up where its learned maps disagree "
                     "with the axiomatic ones (align.agreement_rotation)")
ap.add_argument("--model", metavar="PATH",
                help="the model of the learned passes: a run or saved-model folder (default: the "
                     "shipped one)")
ap.add_argument("--only", nargs="+", metavar="SHAPE",
                help="with --agreement: check only these shapes, the rest keep their entries "
                     "(a measurement: not with --write)")
ap.add_argument("--flip-check", action="store_true",
                help="with --learned: also refine from the half turn, keep the lower energy")
ap.add_argument("--cross-check", action="store_true",
                help="after the rest: refit every shape of the file, as aligned, to FAUST_r's "
                     "tr_reg_000 as its file aligns it (align.learned_rotation, shipped model; no "
                     "ground truth) and report how far the refit turns it: do the datasets' "
                     "frames agree?")
args = ap.parse_args()
if args.only and (args.write or not args.agreement):
    ap.error("--only needs --agreement and cannot be written (--write)")
common.pin_threads(2)
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402

from fmapjax import align, frames, mesh as M  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
from fmapjax.data.prepare import alignment_file  # noqa: E402
from fmapjax.model import load as load_model  # noqa: E402

root = common.data_root()
CACHE = common.cache_dir()
# Each dataset's reference shape and, for a chain, the shape that puts the reference in the
# common frame: SCAPE_a shapes match best to another SCAPE_a shape, so mesh052 is aligned
# to FAUST_r's tr_reg_000 first and the others to it. SMAL_r: relative to its first shape.
REFERENCE = {"FAUST_r": ("FAUST_r", "tr_reg_000", None),
             "SCAPE_a": ("SCAPE_a", "mesh052", ("FAUST_r", "tr_reg_000")),
             "SMAL_r": ("SMAL_r", None, None)}


def partners(meshes, table, s, k):
    """The k shapes of `table` most confidently aligned, as references for shape s."""
    return [(p, meshes[p], table[p]) for p in align.confident_partners(table, s, k)]


for name in args.datasets:
    shapes = D.shape_names(name, root=root)
    ref_ds, ref_shape, chain = REFERENCE[name]
    ref_shape = ref_shape or shapes[0]
    ref_mesh = D.load_shape(ref_ds, ref_shape, root)
    humans = name != "SMAL_r"
    ref_alignment = frames.IDENTITY
    if chain:
        ref_alignment = align.reference_rotation(ref_mesh, D.load_shape(*chain, root),
                                                 frames.IDENTITY, "/".join(chain), CACHE)
    meshes = {s: D.load_shape(name, s, root) for s in shapes}
    out = alignment_file(name)
    t0 = time.perf_counter()
    if args.from_file:
        auto = frames.load_alignments(out)
        previous = json.loads(out.read_text())["meta"]
    else:
        auto = {s: align.reference_rotation(m, ref_mesh, ref_alignment, f"{ref_ds}/{ref_shape}",
                                            CACHE, resolve_facing=humans)
                for s, m in meshes.items()}
    if args.consensus:
        first = dict(auto)
        picks = [shapes[int(i)] for i in np.linspace(0, len(shapes) - 1, args.consensus + 1)]
        for s, m in meshes.items():
            refs = [(f"{ref_ds}/{ref_shape}", ref_mesh, ref_alignment)]
            refs += [(p, meshes[p], first[p]) for p in picks if p != s][: args.consensus]
            auto[s] = align.consensus_rotation(m, refs, CACHE, resolve_facing=humans)
    if args.learned:
        model = load_model(args.model)
        ref_key = ref_shape
        if chain:  # the chain's reference itself, refined against the chain's shape
            auto[ref_key] = align.learned_rotation(ref_mesh, auto[ref_key],
                                                   D.load_shape(*chain, root), frames.IDENTITY,
                                                   model, "/".join(chain), cache_dir=CACHE)
        for s in shapes:
            if s != ref_key:
                auto[s] = align.learned_rotation(meshes[s], auto[s], ref_mesh, auto[ref_key],
                                                 model, f"{ref_ds}/{ref_shape}",
                                                 flip_check=args.flip_check, cache_dir=CACHE)
    if args.learned_consensus:
        import jax

        model = load_model(args.model)
        so_far = dict(auto)
        for s in shapes:
            refs = partners(meshes, so_far, s, args.learned_consensus)
            auto[s] = align.learned_consensus_rotation(meshes[s], refs, model, CACHE)
            print(f"  {s}: {auto[s].method} confidence {auto[s].confidence:.2f}", flush=True)
            jax.clear_caches()  # each new pair of mesh sizes compiles anew; keep memory flat
    if args.agreement:
        import jax

        model = load_model(args.model)
        so_far = dict(auto)
        for s in args.only or shapes:
            refs = partners(meshes, so_far, s, args.agreement)
            auto[s], table = align.agreement_rotation(meshes[s], so_far[s], refs, model,
                                                      cache_dir=CACHE)
            kept = table[table[:, 0] == 0.0, 1][0]
            print(f"  {s}: disagreement kept {kept:.4f}, lowest {table[:, 1].min():.4f} at yaw "
                  f"{table[table[:, 1].argmin(), 0]:+.0f}"
                  + (" -> turned" if auto[s] is not so_far[s] else ""), flush=True)
            jax.clear_caches()
    secs = (time.perf_counter() - t0) / len(shapes)
    if out.exists():  # hand-set entries (method "manual...") survive a regeneration
        kept = {s: a for s, a in frames.load_alignments(out).items() if a.method.startswith("manual")}
        auto.update(kept)
        if kept:
            print(f"  kept hand-set entries: {', '.join(sorted(kept))}")
    geo = {s: align.geometric_rotation(m) for s, m in meshes.items()}
    if args.write:
        first = (f"axiomatic map to {ref_ds}/{ref_shape}"
                 + (f" (itself aligned the same way to {'/'.join(chain)})" if chain else "")
                 + f"; {'FAUST_r/tr_reg_000' if humans else f'{ref_ds}/{ref_shape}'} as stored is "
                 "the common frame (up +y, facing +z); robust Kabsch on the matched points"
                 + ("; facing sign by the toe vote" if humans else ""))
        command = " ".join(["python benchmarks/alignment.py"] + sys.argv[1:])
        if args.from_file:  # this run's passes continue the file's own
            first, command = previous["method"], previous["command"] + " && " + command
        frames.save_alignments(out, auto, meta={
            "method": first
                      + (f"; second pass: consensus over {args.consensus} other shapes aligned "
                         "by the first pass and the reference" if args.consensus else "")
                      + (f"; then refined by Kabsch on the learned map of {args.model or 'the shipped model'} to the "
                         "reference (align.learned_rotation"
                         + (", half-turn checked by the learned energy)" if args.flip_check else ")")
                         if args.learned else "")
                      + (f"; then, for each shape, the axiomatic fit and the learned pass against "
                         f"the {args.learned_consensus} shapes the previous pass was most confident of, "
                         "each estimate and its half turn scored by the mean learned energy "
                         "against them (align.learned_consensus_rotation)"
                         if args.learned_consensus else "")
                      + (f"; then each shape checked against the {args.agreement} shapes aligned "
                         "most confidently so far: turned about up where its learned maps "
                         "disagree with the axiomatic maps (align.agreement_rotation)"
                         if args.agreement else ""),
            "command": command, "date": time.strftime("%Y-%m-%d"),
            "ground_truth_used": False})
    # measurement (ground truth used only here)
    ds_ref = ref_shape if ref_ds == name else shapes[0]
    vts = {s: D.load_vts(name, s, meshes[s].n_vertices, root) for s in shapes}
    for label, result in (("reference", auto), ("geometric", geo)):
        errs = []
        for s in shapes:
            ai, ar = frames.apply(meshes[s], result[s]), frames.apply(meshes[ds_ref], result[ds_ref])
            R = frames.kabsch(ai.vertices[vts[s]], ar.vertices[vts[ds_ref]])
            errs.append(frames.rotation_angle(R))
        errs = np.array(errs)
        up_true = {"+y": [0, 1.0, 0], "+x": [1.0, 0, 0]}[D.spec(name).up]
        up_err = [float(np.degrees(np.arccos(np.clip((result[s].rotation @ up_true)[1], -1, 1))))
                  for s in shapes]
        worst = shapes[int(errs.argmax())]
        print(f"{name} {label}: {len(shapes)} shapes vs {ds_ref}: median {np.median(errs):.1f} deg, "
              f"p95 {np.percentile(errs, 95):.1f}, >30 deg: {(errs > 30).sum()} (worst {worst} "
              f"{errs.max():.1f}); up axis vs stored: median {np.median(up_err):.1f}, "
              f"max {max(up_err):.1f}" + (f"; {secs:.1f} s/shape" if label == "reference" else ""),
              flush=True)
        if label == "reference":
            print("  over 30 deg: " + (", ".join(f"{s} {e:.0f}" for s, e in zip(shapes, errs)
                                                  if e > 30) or "none"), flush=True)
    if args.rotated:
        rng = np.random.default_rng(0)
        errs = []
        for s in shapes:
            Q = M.random_rotation(rng)
            a = align.reference_rotation(M.rotate(meshes[s], Q), ref_mesh, ref_alignment,
                                         cache_dir=CACHE, resolve_facing=humans)
            errs.append(frames.rotation_angle(a.rotation @ Q @ auto[s].rotation.T))
        errs = np.array(errs)
        print(f"{name} reference, randomly rotated inputs: deviation from the unrotated "
              f"result median {np.median(errs):.1f} deg, max {errs.max():.1f}", flush=True)
if args.cross_check:
    import jax

    model = load_model(args.model)
    faust_ref = D.load_shape("FAUST_r", "tr_reg_000", root)
    faust_al = frames.load_alignments(alignment_file("FAUST_r"))["tr_reg_000"]
    for name in args.datasets:
        table = frames.load_alignments(alignment_file(name))
        turns, ups = {}, {}
        for s, a in table.items():
            R = align.learned_rotation(D.load_shape(name, s, root), a, faust_ref, faust_al, model,
                                       "FAUST_r/tr_reg_000", cache_dir=CACHE).rotation @ a.rotation.T
            turns[s], ups[s] = frames.rotation_angle(R), float(np.degrees(np.arccos(np.clip(R[1, 1], -1, 1))))
            jax.clear_caches()
        t = np.array(list(turns.values()))
        worst = max(turns, key=turns.get)
        print(f"{name} file vs FAUST_r/tr_reg_000, learned refit (no ground truth): turn median "
              f"{np.median(t):.1f} deg, max {t.max():.1f} ({worst}), >30 deg: {(t > 30).sum()}; "
              f"up moved: median {np.median(list(ups.values())):.1f}, max {max(ups.values()):.1f}",
              flush=True)
print(common.machine())
