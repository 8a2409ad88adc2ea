"""
The twin critics' MLP eager against ``torch.compile`` (Inductor, C++ wrapper), in the three ways an
update uses it: the target's forward without gradients, the critic loss's forward and backward into
the weights, and the actor loss's backward into the actions only.

    python benchmarks/compile_critic.py --net sb3 --rounds 30

Humanoid-v4's sizes (376 observation features, 17 actions), batch 256, one thread. Eager and
compiled calls alternate; each cell is the fastest of ``--rounds`` chunks of 20 calls (the least
disturbed by other work on the machine), in microseconds per call.
"""

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch as th
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from sb3_dsac.common.torch_layers import BatchedMLP

NETS = {"sb3": ([256, 256], nn.ReLU), "paper": ([256] * 5, nn.GELU)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--net", choices=list(NETS), default="sb3")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--python-wrapper", action="store_true", help="Inductor's default Python wrapper instead of C++")
    parser.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)))
    args = parser.parse_args()
    th.set_num_threads(1)
    os.sched_setaffinity(0, {args.cpu})
    import torch._inductor.config

    torch._inductor.config.cpp_wrapper = not args.python_wrapper

    net_arch, activation = NETS[args.net]
    net = BatchedMLP(2, 376 + 17, 2, net_arch, activation)
    obs, actions = th.randn(256, 376), th.randn(256, 17)
    compiled = th.compile(net.forward, dynamic=False)

    def target(forward: Callable[..., th.Tensor]) -> None:
        with th.no_grad():
            forward(obs, actions)

    def critic_loss(forward: Callable[..., th.Tensor]) -> None:
        forward(obs, actions).sum().backward()

    def actor_loss(forward: Callable[..., th.Tensor]) -> None:
        policy_actions = actions.clone().requires_grad_(True)
        forward(obs, policy_actions).sum().backward(inputs=[policy_actions])

    print(f"| use ({args.net} nets) | eager, us | compiled, us | time compiled / eager |")
    print("|---|---|---|---|")
    for name, call in (
        ("target (no grad)", target),
        ("critic loss (weights)", critic_loss),
        ("actor loss (actions)", actor_loss),
    ):
        for _ in range(5):  # compile and warm up
            call(net.forward), call(compiled)
        best = {"eager": float("inf"), "compiled": float("inf")}
        for _ in range(args.rounds):
            for key, forward in (("eager", net.forward), ("compiled", compiled)):
                start = time.perf_counter()
                for _ in range(20):
                    call(forward)
                best[key] = min(best[key], (time.perf_counter() - start) / 20 * 1e6)
        print(f"| {name} | {best['eager']:.0f} | {best['compiled']:.0f} | {best['compiled'] / best['eager']:.2f}x |")


if __name__ == "__main__":
    main()
