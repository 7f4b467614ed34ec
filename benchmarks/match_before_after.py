"""The time of `fmapjax match` in a new process, this checkout against another, alternating.

    python benchmarks/match_before_after.py BEFORE [--pairs 80:81 82:83 84:85] [--repeats 4]

BEFORE: another checkout of fmapjax (e.g. `git worktree add ../before HEAD~1`), run with
this checkout's interpreter and BEFORE on PYTHONPATH. Each checkout runs `fmapjax match`
on each FAUST_r pair in a process of its own, in turns (which goes first swaps every
repeat), with a program folder of its own warmed up once and no cached spectra, as
`match_speed.py` runs it. A change worth a few percent hides in the host's noise next to
pyFM (single runs move by ±20%); side by side, each pair's ratio compares two runs made
seconds apart. Prints every run and the median ratio after / before.
"""
import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

here = Path(__file__).resolve().parents[1]
ap = argparse.ArgumentParser()
ap.add_argument("before", help="the other checkout's root (it holds fmapjax/)")
ap.add_argument("--pairs", nargs="+", default=["80:81", "82:83", "84:85"])
ap.add_argument("--repeats", type=int, default=4)
args = ap.parse_args()
trees = {"before": Path(args.before).resolve(), "after": here}
if not (trees["before"] / "fmapjax" / "__init__.py").exists():
    sys.exit(f"{args.before}: no fmapjax/ there")
off = str(common.data_root() / "FAUST_r" / "off" / "tr_reg_{:03d}.off")
entry = "import sys; from fmapjax.cli import entry; sys.argv = ['fmapjax'] + sys.argv[1:]; entry()"
tmp = Path(tempfile.mkdtemp())


def run(name: str, i: int, j: int) -> float:
    cache = tmp / name
    shutil.rmtree(cache / "spectra", ignore_errors=True)
    t = time.perf_counter()
    # cwd outside both trees, so that neither shadows the one on PYTHONPATH
    subprocess.run([sys.executable, "-c", entry, "--cache-dir", str(cache), "match",
                    off.format(i), off.format(j), "--out", str(tmp / name / "out")],
                   check=True, capture_output=True, cwd=tmp,
                   env={**os.environ, "PYTHONPATH": str(trees[name])})
    return time.perf_counter() - t


print(f"benchmarks/match_before_after.py {' '.join(sys.argv[1:])}; {common.machine()}")
for name in trees:
    run(name, 98, 99)  # warm-up: each checkout's programs kept in its folder
times = {name: [] for name in trees}
for rep in range(args.repeats):
    order = list(trees) if rep % 2 == 0 else list(trees)[::-1]
    for pair in args.pairs:
        i, j = map(int, pair.split(":"))
        for name in order:
            times[name].append(run(name, i, j))
        print(f"{i}:{j}: before {times['before'][-1]:.2f} s, after {times['after'][-1]:.2f} s",
              flush=True)
b, a = times["before"], times["after"]
ratios = [y / x for x, y in zip(b, a)]
print(f"median before {statistics.median(b):.2f} s, after {statistics.median(a):.2f} s; "
      f"median ratio after / before {statistics.median(ratios):.3f}; "
      f"after faster in {sum(r < 1 for r in ratios)} of {len(ratios)}")
shutil.rmtree(tmp)
