"""The time of `fmapjax match` from the command line against pyFM's pipeline, side by side.

    python benchmarks/match_speed.py [--pairs 80:81 82:83 84:85] [--repeats 1] [--many 20]
                                     [--pyfm-python ../venv-pyfm/bin/python]

One process per pair, as a user's script runs them, alternating fmapjax and pyFM on each
FAUST_r pair (5000 vertices each), both with the machine's default threads:
- fmapjax: `fmapjax match SRC TGT --out P` (the default: learned and axiomatic maps,
  automatic alignment, ZoomOut), with a cache folder of its own per run, so each run
  decomposes its meshes as for a user's new scans; fmapjax's compiled programs
  (`fmapjax.programs`) and XLA's cache of the others are those kept by one earlier
  warm-up run (what any second use of the command finds);
- pyFM 1.3.1 (`pyfm_runner.py`, its README Quickstart: 150 eigenpairs, WKS, fit, ZoomOut
  30 -> 110), in its own venv.
Wall times of the whole process; the stages from each tool's own report; --repeats times
over the pairs (the machine's own noise moves a single run by ±20%), reported as the
medians of the runs and the median of their ratios. Then --many
seeded test pairs in one process each: `fmapjax match --pairs FILE` and pyfm_runner.py
with every pair (it keeps each processed mesh, as fmapjax keeps spectra).
"""
import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

here = Path(__file__).resolve().parent
ap = argparse.ArgumentParser()
ap.add_argument("--pairs", nargs="+", default=["80:81", "82:83", "84:85"])
ap.add_argument("--repeats", type=int, default=1, help="runs of each pair, alternating")
ap.add_argument("--many", type=int, default=20, help="pairs matched in one process (0: skip)")
ap.add_argument("--pyfm-python", default=str(here.parents[1] / "venv-pyfm" / "bin" / "python"))
args = ap.parse_args()
root = common.data_root()
fmapjax_exe = shutil.which("fmapjax") or sys.exit("fmapjax is not on PATH: pip install -e .")
if not Path(args.pyfm_python).exists():
    sys.exit(f"{args.pyfm_python}: no pyFM interpreter; python -m venv venv-pyfm && "
             "venv-pyfm/bin/pip install pyfmaps==1.3.1")


def off(i: int) -> str:
    return str(root / "FAUST_r" / "off" / f"tr_reg_{i:03d}.off")


def run(cmd, env=None) -> tuple[float, str]:
    t = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t
    if done.returncode:
        sys.exit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    return wall, done.stdout


def fmapjax_stages(stdout: str) -> list[dict]:
    """The stages `fmapjax match` printed for each pair: 'in T s (stage S s, ...)'."""
    out = []
    for m in re.finditer(r"in ([\d.]+) s \((.*)\)", stdout):
        stages = dict((k, float(v)) for k, v in re.findall(r"([\w -]+?) ([\d.]+) s", m.group(2)))
        out.append({"match": float(m.group(1)), **{k.strip(): v for k, v in stages.items()}})
    return out


def keep_warm(warm: Path, cache: Path) -> None:
    """Give a fresh cache folder what the warm-up run kept in `warm` (no spectra):
    fmapjax's compiled programs (none under FMAPJAX_KEEP_PROGRAMS=0) and XLA's cache."""
    for kept in ("xla", "programs"):
        if (warm / kept).exists():
            shutil.copytree(warm / kept, cache / kept)


print(f"benchmarks/match_speed.py {' '.join(sys.argv[1:])}; {common.machine()}")
with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    warm = tmp / "warm"
    run([fmapjax_exe, "--cache-dir", str(warm), "match", off(98), off(99), "--out",
         str(tmp / "w")])  # keeps the compiled programs; another pair, so no spectra reused
    rows = []
    for n, pair in enumerate(args.pairs * args.repeats):
        i, j = map(int, pair.split(":"))
        cache = tmp / f"cache{n}"
        keep_warm(warm, cache)
        fj_wall, fj_out = run([fmapjax_exe, "--cache-dir", str(cache), "match", off(i), off(j),
                               "--out", str(tmp / f"fj{n}")])
        py_wall, _ = run([args.pyfm_python, str(here / "pyfm_runner.py"), str(root),
                          str(tmp / f"py{n}"), pair])
        py = {k: v[0] for k, v in json.loads((tmp / f"py{n}" / "timings.json").read_text()).items()}
        stages = fmapjax_stages(fj_out)[0]
        rows.append({"pair": pair, "fmapjax": fj_wall, "pyfm": py_wall, "fmapjax_stages": stages,
                     "pyfm_stages": py})
        print(f"{pair}: fmapjax {fj_wall:.1f} s (match {stages['match']:.1f}: "
              + ", ".join(f"{k} {v:.1f}" for k, v in stages.items() if k != "match")
              + f"), pyFM {py_wall:.1f} s (" + ", ".join(f"{k} {v:.1f}" for k, v in py.items())
              + f"); ratio {fj_wall / py_wall:.2f}", flush=True)
    fj = statistics.median(r["fmapjax"] for r in rows)
    py = statistics.median(r["pyfm"] for r in rows)
    ratio = statistics.median(r["fmapjax"] / r["pyfm"] for r in rows)
    print(f"\none process per pair, median of {len(rows)}: fmapjax {fj:.1f} s, pyFM {py:.1f} s, "
          f"ratio {fj / py:.2f}; median ratio of a run {ratio:.2f}")

    if args.many:
        import numpy as np

        names = list(range(80, 100))
        every = [(a, b) for k, a in enumerate(names) for b in names[k + 1:]]
        pick = np.random.default_rng(0).choice(len(every), args.many, replace=False)
        pairs = [every[k] for k in sorted(pick)]
        listing = tmp / "pairs.txt"
        listing.write_text("".join(f"{off(a)} {off(b)}\n" for a, b in pairs))
        cache = tmp / "cache_many"
        keep_warm(warm, cache)
        fj_wall, fj_out = run([fmapjax_exe, "--cache-dir", str(cache), "match", "--pairs",
                               str(listing), "--out", str(tmp / "many")])
        py_wall, _ = run([args.pyfm_python, str(here / "pyfm_runner.py"), str(root),
                          str(tmp / "py_many"), *[f"{a}:{b}" for a, b in pairs]])
        shapes = len({s for p in pairs for s in p})
        print(f"{args.many} pairs ({shapes} shapes) in one process: fmapjax {fj_wall:.1f} s "
              f"({fj_wall / args.many:.1f} s a pair), pyFM {py_wall:.1f} s "
              f"({py_wall / args.many:.1f} s a pair); ratio {fj_wall / py_wall:.2f}")
