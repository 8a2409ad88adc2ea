"""
What an alpha controller did in each run of a learning protocol: its ``V`` and alpha per epoch.

Reads the SB3 logger tables that each run prints to its ``point.log`` (``adapt/variance``,
``adapt/alpha``, ``adapt/in_band_fraction``, ``adapt/variance_reference``) and prints one markdown row
per run: the divisor of ``V``, ``V`` at the first epoch, its median and its last value, alpha at the
last epoch and the share of epochs in the band.

    python benchmarks/controller_epochs.py -f logs/learning --protocol controller-pendulum
"""

import argparse
import re
import statistics
from pathlib import Path

from learning import PROTOCOLS, run_folder


def logged(text: str, key: str) -> list[float]:
    """Every value of ``adapt/<key>`` in an SB3 logger dump, in order."""
    return [float(value) for value in re.findall(rf"^\|    {key} +\| ([-0-9.e+naif]+)", text, re.M)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--folder", type=Path, default=Path("logs/learning"))
    parser.add_argument("--protocol", choices=list(PROTOCOLS), default="controller-pendulum")
    parser.add_argument("--rows", nargs="+", help="only these rows (default: every row whose runs logged a controller)")
    args = parser.parse_args()
    spec = PROTOCOLS[args.protocol]
    print("| row | seed | divisor of V (last) | V: first / median / last epoch | alpha, last epoch | epochs in band |")
    print("|---|---|---|---|---|---|")
    for row in args.rows or list(spec.rows):
        for seed in spec.seeds:
            # point.log sits in the grid point's folder, two levels above its rl-zoo3 run folder
            log = run_folder(args.folder, args.protocol, row, seed).parents[1] / "point.log"
            text = log.read_text() if log.is_file() else ""
            variance, alpha = logged(text, "variance"), logged(text, "alpha")
            if not variance:
                continue
            reference, in_band = logged(text, "variance_reference"), logged(text, "in_band_fraction")
            print(
                f"| {row} | {seed} | {reference[-1]:.3g} | {variance[0]:.3g} / {statistics.median(variance):.3g} / "
                f"{variance[-1]:.3g} | {alpha[-1]:.2g} | {in_band[-1]:.0%} |"
            )


if __name__ == "__main__":
    main()
