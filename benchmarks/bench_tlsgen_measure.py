"""Break measurement on tlsgen's scans (an independent generator): a check, not a target.

Each seed's scan goes through its PTX text, crackwatch's PTX reader and `analyze`, and
is scored against tlsgen's truth with the buffer method (5 mm), as bench_measure scores
our own simulator's scenes. tlsgen draws 2-4 cracks per seed, a crossing (an X at 40-90
degrees) with probability 0.6 or more (its README). Nothing here feeds a constant.

    .venv/bin/python benchmarks/bench_tlsgen_measure.py --tlsgen PATH/tlsgen.py \\
        [--seeds 0,1,2] [--step-mrad 7]
"""

from __future__ import annotations

import argparse

import numpy as np
from robust_tlsgen import load_tlsgen, tlsgen_scan, truth_for_score

from crackwatch.daemon.pipeline import analyze
from scoring import score, summarize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tlsgen", required=True, help="tlsgen.py")
    parser.add_argument("--seeds", default="0,1,2,3,4,5")
    parser.add_argument("--step-mrad", type=float, default=7.0)
    args = parser.parse_args()
    module = load_tlsgen(args.tlsgen)
    print(f"tlsgen, step {args.step_mrad:g} mrad; width errors mm (true median mm)")
    print(f"{'seed':>4} {'cracks':>6} {'spacing':>7} {'compl':>6} {'corr':>6} {'qual':>6}  widths")
    scores = []
    spacings = []
    for seed in (int(s) for s in args.seeds.split(",")):
        scan, truth = tlsgen_scan(module, seed=seed, step_mrad=args.step_mrad)
        doc = analyze(scan).to_json(source=f"tlsgen seed {seed}")
        s = score(doc, truth_for_score(truth))
        scores.append(s)
        spacing = doc["reference"]["point_spacing_mm"]
        spacings.append(spacing)
        widths = " ".join(
            f"{b.width_error_mm:+.2f}({b.true_width_mm:.1f})"
            if b.width_error_mm is not None else f"miss({b.true_width_mm:.1f})"
            for b in s.breaks
        )  # fmt: skip
        print(
            f"{seed:>4} {len(truth['cracks']):>6} {spacing:>7.2f} {s.completeness:>6.3f} "
            f"{s.correctness:>6.3f} {s.quality:>6.3f}  {widths}"
        )
    total = summarize(scores)
    errors = [
        abs(b.width_error_mm) for s in scores for b in s.breaks if b.width_error_mm is not None
    ]
    spacing = float(np.median(spacings))
    print(
        f"SUMMARY completeness {total['completeness']:.3f}, correctness "
        f"{total['correctness']:.3f}, quality {total['quality']:.3f}, mean |width error| "
        f"{np.mean(errors):.2f} mm, median {np.median(errors):.2f} mm (spacing {spacing:.2f} "
        f"mm, a quarter is {spacing / 4:.2f}); worst quality "
        f"{min(s.quality for s in scores):.3f}"
    )


if __name__ == "__main__":
    main()
