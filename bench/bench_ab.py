"""A/B of two source trees' frame times: bench_render.py --mida-only of tree A and of tree B in
alternating fresh processes, rounds pooled by their medians (the machine's drift falls on both).

    .venv/bin/python bench/bench_ab.py /path/to/old/tree . --rounds 4 --styles dvr,mida,dvr_shaded,mip,minip

Each tree runs its own bench/bench_render.py with this venv's python, so each measures its own
engine the way its own code does (both time the engine's frame up to the read-back that waits for
the GPU, and the whole render() operator). Each tree places the orbit with its own
engine/framing.py: where the framing changed, the silhouettes differ and so do the times (compare
the saved out/bench/mida_R32F_*.png); bench/ab_fixed_cameras.py fixes the cameras instead. Prints per style the medians of the per-round medians
and the ratio B / A of each, and the fastest round's (the frame times of this machine's
processes are bimodal: a round's median is ~13 or ~20 ms for the same code).
"""

import argparse
import os
import re
import statistics
import subprocess
import sys

LINE = re.compile(r"MIDA (\w+)/(\w+): engine median\s+([\d.]+) ms, render\(\) median\s+([\d.]+) ms")


def run_round(tree, args):
    cmd = [sys.executable, os.path.join(tree, "bench", "bench_render.py"), "--mida-only", "--no-doc",
           "--frames", str(args.frames), "--warmup", str(args.warmup), "--rounds", "1",
           "--formats", "R32F", "--styles", args.styles]
    out = subprocess.run(cmd, cwd=tree, capture_output=True, text=True, check=True).stdout
    found = {}
    for style, _fmt, engine, render in LINE.findall(out):
        found[style] = (float(engine), float(render))
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tree_a")
    ap.add_argument("tree_b")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--styles", default="dvr,mida,dvr_shaded,mip,minip")
    args = ap.parse_args()
    results = {"A": [], "B": []}
    for r in range(args.rounds):
        order = ("A", "B") if r % 2 == 0 else ("B", "A")     # alternate who goes first
        for side in order:
            tree = args.tree_a if side == "A" else args.tree_b
            results[side].append(run_round(tree, args))
            print(f"round {r + 1} {side}: " + ", ".join(f"{s} {e:.1f}/{t:.1f}"
                                                      for s, (e, t) in results[side][-1].items()), flush=True)
    print(f"\n| style | A engine ms | B engine ms | B/A | fastest rounds A / B ms | B/A | A render() ms | B render() ms | B/A |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for style in args.styles.split(","):
        a = [r[style] for r in results["A"] if style in r]
        b = [r[style] for r in results["B"] if style in r]
        if not a or not b:
            continue
        ae, be = statistics.median(x[0] for x in a), statistics.median(x[0] for x in b)
        at, bt = statistics.median(x[1] for x in a), statistics.median(x[1] for x in b)
        # the fastest round of each: this machine's frame times are bimodal between processes
        af, bf = min(x[0] for x in a), min(x[0] for x in b)
        print(f"| {style} | {ae:.1f} | {be:.1f} | {be / ae:.2f} | {af:.1f} / {bf:.1f} | {bf / af:.2f} | {at:.1f} | "
              f"{bt:.1f} | {bt / at:.2f} |")


if __name__ == "__main__":
    main()
