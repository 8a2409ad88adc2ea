"""
Paired A/B of DSAC's training speed: the checkout against an earlier commit, in one process.

This machine's speed drifts by up to 2x within minutes (other tenants), so two runs of
``throughput.py`` minutes apart cannot tell a 5 % change. Here both versions train side by side:
the commit's ``sb3_dsac`` is extracted (``git archive``) and imported under another name, both models
are built with the same settings, and short chunks of env steps alternate, old new old new ...;
the result is the median over the rounds of the within-round ratio new / old.

    python benchmarks/paired_ab.py --base 6b4ed60 --critic quantile --net sb3 --rounds 60 --chunk 10

Run it with ``--cpu`` pinned (the default, as ``throughput.py``) and nothing else busy.
"""

import argparse
import importlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import torch as th

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the checkout's sb3_dsac, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parent))
from throughput import NETS, make_model, pin_to_cpu  # noqa: E402

#: The name the base commit's package is imported under
BASE_PACKAGE = "sb3_dsac_base"


def extract_base(commit: str, folder: Path) -> None:
    """Write ``commit``'s ``sb3_dsac`` into ``folder`` as the package ``sb3_dsac_base``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "sb3_dsac"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    (folder / "sb3_dsac").rename(folder / BASE_PACKAGE)
    for path in (folder / BASE_PACKAGE).rglob("*.py"):
        path.write_text(path.read_text().replace("sb3_dsac", BASE_PACKAGE))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, help="the commit to compare the checkout against")
    parser.add_argument("--critic", choices=["gaussian", "quantile"], default="gaussian")
    parser.add_argument("--net", choices=list(NETS), default="sb3")
    parser.add_argument("--env", default="Humanoid-v4")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--chunk", type=int, default=10, help="env steps per timed chunk")
    parser.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)))
    args = parser.parse_args()
    th.set_num_threads(1)
    pin_to_cpu(args.cpu)
    warnings.filterwarnings("ignore", category=DeprecationWarning)

    with tempfile.TemporaryDirectory() as folder:
        extract_base(args.base, Path(folder))
        sys.path.insert(0, folder)
        # throughput.py's settings (batch 256, one gradient step per env step, seed 0), each version's DSAC
        algo = "dsac-quantile" if args.critic == "quantile" else "dsac"
        base, new = (
            make_model(algo, args.env, args.net, args.learning_starts, seed=0, dsac=importlib.import_module(package).DSAC)
            for package in (BASE_PACKAGE, "sb3_dsac")
        )
        for model in (base, new):
            model.learn(args.learning_starts + 50)
        rates: tuple[list[float], list[float]] = ([], [])
        for _ in range(args.rounds):
            for model, store in zip((base, new), rates, strict=True):
                start = time.perf_counter()
                model.learn(args.chunk, reset_num_timesteps=False)
                store.append(args.chunk / (time.perf_counter() - start))
    ratios = [b / a for a, b in zip(*rates, strict=True)]
    low, _, high = statistics.quantiles(ratios, n=4)
    print(
        f"{args.env} {args.critic} {args.net}: base {args.base} {statistics.median(rates[0]):.1f} steps/s, "
        f"checkout {statistics.median(rates[1]):.1f} steps/s; checkout / base {statistics.median(ratios):.3f} "
        f"(quartiles {low:.3f} to {high:.3f}; {args.rounds} rounds of {args.chunk} steps)"
    )


if __name__ == "__main__":
    main()
