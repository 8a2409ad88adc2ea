"""
What an alpha controller did in each run of a learning protocol: its ``V`` and alpha per epoch.

Reads the SB3 logger tables that each run prints to its ``point.log`` (``adapt/variance``,
``adapt/alpha``, ``adapt/in_band_fraction``, ``adapt/variance_reference``) and prints one markdown row
per run: the divisor of ``V``, ``V`` at the first epoch, its median and its last value, alpha at the
last epoch and the share of epochs in the band.

    python benchmarks/controller_epochs.py -f logs/learning --protocol controller-pendulum --env Pendulum-v1
"""

import argparse
import re
import statistics
from pathlib import Path


def logged(text: str, key: str) -> list[float]:
    """Every value of ``adapt/<key>`` in an SB3 logger dump, in order."""
    return [float(value) for value in re.findall(rf"^\|    {key} +\| ([-0-9.e+naif]+)", text, re.M)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--folder", type=Path, default=Path("logs/learning"))
    parser.add_argument("--protocol", default="controller-pendulum")
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--rows", nargs="+", help="only these rows (default: every row with a controller)")
    args = parser.parse_args()
    print("| row | seed | divisor of V (last) | V: first / median / last epoch | alpha, last epoch | epochs in band |")
    print("|---|---|---|---|---|---|")
    for row_dir in sorted((args.folder / args.protocol / args.env).iterdir()):
        if args.rows and row_dir.name not in args.rows:
            continue
        for log in sorted(row_dir.glob("seed*/point.log"), key=lambda path: int(path.parent.name[4:])):
            text = log.read_text()
            variance, alpha = logged(text, "variance"), logged(text, "alpha")
            if not variance:
                continue
            reference, in_band = logged(text, "variance_reference"), logged(text, "in_band_fraction")
            print(
                f"| {row_dir.name} | {log.parent.name[4:]} | {reference[-1]:.3g} | {variance[0]:.3g} / "
                f"{statistics.median(variance):.3g} / {variance[-1]:.3g} | {alpha[-1]:.2g} | {in_band[-1]:.0%} |"
            )


if __name__ == "__main__":
    main()
