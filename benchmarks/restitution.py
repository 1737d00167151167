"""Measure the shell's effective restitution and contact duration against impact speed.

Prints the markdown table that docs/contact.md quotes (and tests/test_contact.py checks):
    python benchmarks/restitution.py
"""

from __future__ import annotations

import argparse

from tactile_recovery import ContactParams
from tactile_recovery.experiments.impacts import measure_impacts

SPEEDS = [0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--damping-model", default="kelvin-voigt", choices=["kelvin-voigt", "printed"])
    args = ap.parse_args()
    cp = ContactParams(damping_model=args.damping_model)
    wall = measure_impacts(SPEEDS, "wall", contact=cp)
    drop = measure_impacts(SPEEDS, "drop", contact=cp)
    print(f"contact: k = {cp.stiffness:g} N/m, c = {cp.damping:g} N s/m per vertex, "
          f"mu = {cp.friction:g}, damping model {cp.damping_model}")
    print()
    print("| speed [m/s] | wall e | wall contact [ms] | drop e | drop contact [ms] |")
    print("|---|---|---|---|---|")
    for i, s in enumerate(SPEEDS):
        print(f"| {s:.1f} | {wall['restitution'][i]:.3f} | {wall['duration'][i] * 1e3:.1f} | "
              f"{drop['restitution'][i]:.3f} | {drop['duration'][i] * 1e3:.1f} |")


if __name__ == "__main__":
    main()
