"""
Throughput of DSAC's two critics on Humanoid-v4 (1 thread, batch 256, one update per env step,
``policy_delay=2``), for comparing two versions of the package: run it once per version, A B A B,
on a quiet machine, with each version first on ``PYTHONPATH``::

    for v in old new old new; do PYTHONPATH=path/to/$v python benchmarks/before_after.py | sed "s/^/$v /"; done

Prints one JSON line: the median env steps/s of three interleaved 150-step chunks per net and critic.
"""

import json
import statistics
import time
import warnings

import torch as th
from torch import nn

from sb3_dsac import DSAC

NETS = {
    "2x256 ReLU": dict(net_arch=[256, 256], activation_fn=nn.ReLU),
    "5x256 GELU": dict(net_arch=[256] * 5, activation_fn=nn.GELU),
}


def main() -> None:
    th.set_num_threads(1)
    warnings.filterwarnings("ignore")
    out = {}
    for net, kwargs in NETS.items():
        models = {
            critic: DSAC("MlpPolicy", "Humanoid-v4", critic_type=critic, policy_delay=2, learning_starts=1000, seed=0,
                         policy_kwargs=dict(kwargs))
            for critic in ("gaussian", "quantile")
        }  # fmt: skip
        for model in models.values():
            model.learn(1050)
        rates: dict[str, list[float]] = {critic: [] for critic in models}
        for _ in range(3):
            for critic, model in models.items():
                start = time.perf_counter()
                model.learn(150, reset_num_timesteps=False)
                rates[critic].append(150 / (time.perf_counter() - start))
        out[net] = {critic: round(statistics.median(values), 1) for critic, values in rates.items()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
