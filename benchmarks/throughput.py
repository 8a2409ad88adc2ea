"""
Training throughput (env steps per second) of DSAC next to SB3 SAC and sb3-contrib TQC.

Every algorithm trains with batch 256 and one gradient step per env step. Each model first
collects ``--learning-starts`` steps and makes a few updates (warm-up, not timed); then the
timed chunks of ``--chunk`` steps run interleaved, A B C A B C ..., so a noisy neighbour on the
machine hurts every algorithm alike. The table reports the median steps/s over the rounds and,
for each pair, the median over the rounds of the ratio within a round (paired: neighbouring chunks
share the machine's noise, which here drifts by 2x within minutes; many short rounds, e.g.
``--chunk 50 --rounds 20``, pair best). One thread (``torch.set_num_threads(1)``), as the speed guide
(docs/guide/speed.md) explains.

    python benchmarks/throughput.py --envs Humanoid-v4 Swimmer-v5 --nets sb3 paper --algos dsac dsac-quantile sac tqc

TQC runs with 2 critics of 25 quantiles (sb3-contrib's defaults), DSAC-quantile with the same.

``sbx-sac`` and ``sbx-tqc`` are SBX's (``pip install sbx-rl``, JAX) SAC and TQC with the same nets
(GELU as torch's exact erf form) and, with ``--threads 1``, single-threaded XLA; without sbx they
are skipped with a message. ``--policy-delay`` sets DSAC's (and SBX SAC's) actor delay. The
``-medium`` rows run DSAC with ``matmul_precision="medium"``, the ``-reference`` rows with
``update_order="reference"``.

With ``--threads 1`` the whole process is pinned to one CPU (``--cpu``): JAX runs its computations
on a thread of its own beside Python's, so unpinned, SBX used 1.6 cores here where torch uses one.
The script prints each algorithm's CPU time over wall time, which shows what it used.
"""

import argparse
import functools
import os
import statistics
import time
import warnings
from typing import Any

import torch as th
from sb3_contrib import TQC
from stable_baselines3 import SAC
from torch import nn

from sb3_dsac import DSAC

#: Network shapes compared: SB3's default (2 x 256 ReLU) and the paper's Table 2 (5 x 256 GELU).
NETS: dict[str, dict[str, Any]] = {
    "sb3": dict(net_arch=[256, 256], activation_fn=nn.ReLU),
    "paper": dict(net_arch=[256] * 5, activation_fn=nn.GELU),
}
ALGOS = (
    "dsac", "dsac-quantile", "sac", "tqc", "sbx-sac", "sbx-tqc", "dsac-medium", "dsac-quantile-medium",
    "dsac-reference", "dsac-quantile-reference",
)  # fmt: skip
#: The pairs whose ratio the table reports (when both ran)
RATIOS = (
    ("dsac", "sac"),
    ("dsac-quantile", "sac"),
    ("dsac-quantile", "tqc"),
    ("dsac", "sbx-sac"),
    ("dsac-quantile", "sbx-tqc"),
    ("dsac-reference", "dsac"),
    ("dsac-quantile-reference", "dsac-quantile"),
    ("dsac-reference", "sbx-sac"),
    ("dsac-quantile-reference", "sbx-tqc"),
    ("dsac-medium", "sbx-sac"),
    ("dsac-quantile-medium", "sbx-tqc"),
)
#: Quantiles per critic of DSAC-quantile and TQC (TQC's default)
N_QUANTILES = 25


def sbx_policy_kwargs(net: str) -> dict[str, Any]:
    """The same nets in flax: ReLU, or GELU in torch's exact (erf) form."""
    import flax.linen

    activation = {nn.ReLU: flax.linen.relu, nn.GELU: functools.partial(flax.linen.gelu, approximate=False)}
    return dict(net_arch=NETS[net]["net_arch"], activation_fn=activation[NETS[net]["activation_fn"]])


def make_model(
    algo: str, env_id: str, net: str, learning_starts: int, seed: int, policy_delay: int = 1, dsac: type = DSAC
) -> Any:
    """Build one model with the shared settings of the comparison (``dsac``: the class of the DSAC rows)."""
    common = dict(batch_size=256, learning_starts=learning_starts, train_freq=1, gradient_steps=1, seed=seed, verbose=0)
    policy_kwargs = dict(NETS[net])
    if algo.startswith("dsac"):
        # "-medium": the update's matmuls at precision "medium" (bfloat16); "-reference": DSAC-T's update order
        precision = "medium" if algo.endswith("-medium") else None
        quantile = dict(critic_type="quantile", n_quantiles=N_QUANTILES) if "quantile" in algo else {}
        order = dict(update_order="reference") if algo.endswith("-reference") else {}
        return dsac(
            "MlpPolicy", env_id, policy_kwargs=policy_kwargs, policy_delay=policy_delay, matmul_precision=precision,
            **quantile, **order, **common,
        )  # fmt: skip
    if algo == "sbx-sac":
        import sbx

        return sbx.SAC("MlpPolicy", env_id, policy_kwargs=sbx_policy_kwargs(net), policy_delay=policy_delay, **common)
    if algo == "sbx-tqc":
        import sbx

        return sbx.TQC("MlpPolicy", env_id, policy_kwargs=dict(sbx_policy_kwargs(net), n_quantiles=N_QUANTILES), **common)
    if algo == "sac":
        return SAC("MlpPolicy", env_id, policy_kwargs=policy_kwargs, **common)
    if algo == "tqc":
        return TQC("MlpPolicy", env_id, policy_kwargs=dict(policy_kwargs, n_quantiles=N_QUANTILES), **common)
    raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")


def timed_chunk(model: Any, steps: int) -> tuple[float, float]:
    """Train ``steps`` more env steps; return the steps per second and the process's CPU time over wall time."""
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    return steps / wall, (time.process_time() - cpu) / wall


def pin_to_cpu(cpu: int) -> None:
    """Pin every thread of this process, and the threads it starts later, to one CPU."""
    for thread in os.listdir("/proc/self/task"):
        os.sched_setaffinity(int(thread), {cpu})


def run(
    env_id: str, net: str, algos: list[str], args: argparse.Namespace
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Each algorithm's steps/s and CPU time / wall time in every interleaved round."""
    models = {algo: make_model(algo, env_id, net, args.learning_starts, args.seed, args.policy_delay) for algo in algos}
    for model in models.values():  # warm-up: fill learning_starts, first updates
        model.learn(args.learning_starts + args.warmup)
    rates: dict[str, list[float]] = {algo: [] for algo in algos}
    cpu_use: dict[str, list[float]] = {algo: [] for algo in algos}
    for _ in range(args.rounds):
        for algo, model in models.items():
            rate, cpu = timed_chunk(model, args.chunk)
            rates[algo].append(rate)
            cpu_use[algo].append(cpu)
    return rates, cpu_use


def paired_ratio(rates_a: list[float], rates_b: list[float]) -> float:
    """The median over the rounds of ``a / b`` within a round (neighbouring chunks share the machine's noise)."""
    return statistics.median(a / b for a, b in zip(rates_a, rates_b, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Humanoid-v4", "Swimmer-v5"])
    parser.add_argument("--nets", nargs="+", default=list(NETS), choices=list(NETS))
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50, help="untimed steps with updates before the timed chunks")
    parser.add_argument("--chunk", type=int, default=200, help="env steps per timed chunk")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)), help="the CPU of a --threads 1 run")
    parser.add_argument("--policy-delay", type=int, default=1, help="DSAC's and SBX SAC's actor delay")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    if args.threads == 1:  # before jax is imported: XLA single-threaded, as torch, and all on one CPU
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
        pin_to_cpu(args.cpu)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    if any(algo.startswith("sbx-") for algo in args.algos):
        try:
            import sbx  # noqa: F401
        except ImportError:
            print("sbx is not installed (pip install sbx-rl): skipping the sbx-sac and sbx-tqc rows")
            args.algos = [algo for algo in args.algos if not algo.startswith("sbx-")]

    ratios = [(a, b) for a, b in RATIOS if a in args.algos and b in args.algos]
    header = ["env", "nets"] + [f"{a} steps/s" for a in args.algos] + [f"{a} / {b}" for a, b in ratios]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    notes, per_cpu = [], []
    for env_id in args.envs:
        for net in args.nets:
            rates, cpu_use = run(env_id, net, args.algos, args)
            cells = [env_id, net] + [f"{statistics.median(rates[a]):.1f}" for a in args.algos]
            cells += [f"{paired_ratio(rates[a], rates[b]):.2f}x" for a, b in ratios]
            print("| " + " | ".join(cells) + " |", flush=True)
            notes.append(f"{env_id} {net}: " + ", ".join(f"{a} {statistics.median(cpu_use[a]):.2f}" for a in args.algos))
            # Steps per CPU second: the scheduler gives JAX's two threads a larger share of a busy core than
            # torch's one, so on a shared machine the wall-clock ratio mixes speed with that share
            per_second = {a: [r / c for r, c in zip(rates[a], cpu_use[a], strict=True)] for a in args.algos}
            per_cpu.append(
                f"{env_id} {net}: "
                + ", ".join(f"{a} / {b} {paired_ratio(per_second[a], per_second[b]):.2f}x" for a, b in ratios)
            )
    print("\nCPU time / wall time (median over the rounds; 1.00 = one core busy):")
    print("\n".join(notes))
    if ratios:
        print("\nThe ratios in steps per CPU second (the same as above when every row has its core to itself):")
        print("\n".join(per_cpu))


if __name__ == "__main__":
    main()
