"""How well a break's depths pin its width: the family's misfit profile on noiseless beams.

Beams of a known section of the family (`crackwatch.daemon.measure.family`) are
modelled through the footprint with no noise, binned as the measurement bins them (a
quarter of the footprint's sigma), each bin holding `--beams-per-bin` beams of
`--noise-mm` range noise. The family is fitted to them, and the misfit's growth
(chi2, in units of that noise per beam) is printed with the width held at each trial
width, every other parameter refitted. Widths whose chi2 is under 1 (4) are what the
depths cannot tell from the truth at one (two) sigma, whatever the estimator: this
is the information in the depths, not the fit's error.

    .venv/bin/python benchmarks/bench_identifiability.py [--width-mm 5] [--depth-mm 4]
        [--sigma-mm 0.95] [--noise-mm 0.3] [--beams-per-bin 10]

The defaults are the robustness benchmark's 5 mm break (bench_robust.py): 2 mrad at 1 m
through the HDS 7000's footprint (sigma 0.95 mm), about 700 beams across its section.
"""

from __future__ import annotations

import argparse

import numpy as np

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.daemon.measure.family import FamilyStart, SectionShape, misfit_profile, model_depth

# Sections of the family: (exponent, sharp-edge share).
SECTIONS = {"rect": (30.0, 0.95), "semi-ellipse": (2.0, 0.0), "v": (1.0, 0.0)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width-mm", type=float, default=5.0)
    parser.add_argument("--depth-mm", type=float, default=4.0)
    parser.add_argument("--sigma-mm", type=float, default=0.95)
    parser.add_argument("--noise-mm", type=float, default=0.3)
    parser.add_argument("--beams-per-bin", type=int, default=10)
    args = parser.parse_args()
    w, d, sigma = args.width_mm * 1e-3, args.depth_mm * 1e-3, args.sigma_mm * 1e-3
    reach = w / 2 + 3 * sigma + 2e-3
    v = np.arange(-reach, reach, sigma / 4)
    count = np.full(len(v), args.beams_per_bin)
    trial = w * np.arange(0.7, 1.45, 0.05)
    print(f"chi2 of the width held at each trial width (truth {args.width_mm:g} mm)")
    print("| section | " + " | ".join(f"{t * 1e3:.2f}" for t in trial) + " |")
    print("|---" * (len(trial) + 1) + "|")
    for name, (exponent, share) in SECTIONS.items():
        truth = SectionShape(-w / 2, w / 2, 0.0, d, exponent, share)
        section = CrossSection(v, model_depth(v, truth, sigma), count, sigma)
        start = FamilyStart(w, d, 0.0, sigma, args.noise_mm * 1e-3)
        chi2 = misfit_profile(section, start, trial) / (args.noise_mm * 1e-3) ** 2
        print(f"| {name} | " + " | ".join(f"{c:.1f}" for c in chi2) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
