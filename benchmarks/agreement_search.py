"""The agreement check's downhill search (`align.downhill`) against every yaw of its window,
on the pairs `fmapjax eval --path match` scores: the check is made to try all its yaws (so
the evaluation is the full window's), each curve is recorded, and the downhill search is
replayed on it: are the decisions the same, and how many feature passes does it spare?

    python benchmarks/agreement_search.py [--dataset FAUST_r] [--split test] [--pairs 40]
                                          [--model fmapjax/pretrained/faust_cpu] --out DIR
"""
import argparse
import inspect
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--dataset", default="FAUST_r")
ap.add_argument("--split", default="test")
ap.add_argument("--pairs", type=int, default=40)
ap.add_argument("--model", default="fmapjax/pretrained/faust_cpu")
ap.add_argument("--out", required=True, help="the evaluation's folder (errors.json, ...)")
args = ap.parse_args()

from fmapjax import align, cli  # noqa: E402

downhill = align.downhill
ratio = inspect.signature(align.agreement_rotation).parameters["ratio"].default
curves = []


def every_yaw(value, n):
    curve = {i: value(i) for i in range(-n, n + 1)}
    curves.append(curve)
    return curve


def decision(curve: dict) -> int:
    best = min(curve, key=curve.get)
    return best if curve[0] > ratio * curve[best] else 0


align.downhill = every_yaw
print(f"benchmarks/agreement_search.py {' '.join(sys.argv[1:])}; {common.machine()}", flush=True)
cli._keep_compiled_programs(None)
status = cli.main(["eval", args.model, "--path", "match", "--dataset", args.dataset, "--split",
                   args.split, "--pairs", str(args.pairs), "--out", args.out])
if status:
    sys.exit(status)
tried, differ, turns = 0, 0, 0
for k, curve in enumerate(curves):
    found = downhill(curve.get, max(curve))
    tried += len(found)
    turns += decision(curve) != 0
    if decision(found) != decision(curve):
        differ += 1
        print(f"check {k}: every yaw turns by {decision(curve)} steps, downhill by "
              f"{decision(found)}; curve {[round(curve[i], 4) for i in sorted(curve)]}")
every = sum(len(c) for c in curves)
print(f"{len(curves)} checks ({turns} turns): downhill tried {tried} of {every} yaws "
      f"({tried / max(every, 1):.0%}); decisions that differ: {differ}")
