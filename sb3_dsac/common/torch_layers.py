"""Network building blocks shared by the distributional critics."""

import itertools
import math

import torch as th
from torch import nn


class BatchedLinear(nn.Module):
    """
    ``n_members`` independent linear layers evaluated with one batched matrix multiply.

    The weight is shaped ``(n_members, in_features, out_features)`` and the bias
    ``(n_members, 1, out_features)``, so the twin critics cost one ``torch.baddbmm``
    per layer instead of a Python loop over networks. Each member is initialised
    exactly like a separate ``nn.Linear`` (uniform in ``+-1/sqrt(in_features)``).

    :param n_members: Number of independent layers (one per critic)
    :param in_features: Input size
    :param out_features: Output size
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_features) if self.in_features > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: ``(n_members, batch, in_features)``; a stride-0 ``expand`` of a shared input is fine
        :return: ``(n_members, batch, out_features)``
        """
        return th.baddbmm(self.bias, x, self.weight)

    def forward_split(self, inputs: tuple[th.Tensor, ...]) -> th.Tensor:
        """
        The layer applied to the concatenation of ``inputs`` (each ``(batch, d_k)``, shared by the
        members) without building it: one ``baddbmm`` per input with its rows of the weight. So no
        ``torch.cat`` copy is made, and a gradient with respect to one input (the actions, in the
        actor loss) costs a product with its own rows only.
        """
        sizes = [x.shape[-1] for x in inputs]
        if sum(sizes) != self.in_features:
            raise ValueError(f"inputs have {sum(sizes)} features in all, the layer expects {self.in_features}")
        # split, not slicing: the weight's gradient is then one cat of the blocks' gradients, where
        # each slice's backward would fill a zero tensor of the whole weight and add them up
        (first, *rest), blocks = inputs, self.weight.split(sizes, dim=1)
        out = th.baddbmm(self.bias, first.unsqueeze(0).expand(self.n_members, *first.shape), blocks[0])
        for x, rows in zip(rest, blocks[1:], strict=True):
            # In place: baddbmm's backward needs its factors, not the sum it adds to
            out.baddbmm_(x.unsqueeze(0).expand(self.n_members, *x.shape), rows)
        return out

    def forward_branches(self, shared: th.Tensor, branches: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        """
        The layer applied to the concatenation ``(shared, b)`` for each ``b`` in ``branches``, the
        product with the shared input computed once: the critics read the same observations with the
        replay actions and with the policy's actions.

        :param shared: ``(batch, d_shared)``, the leading features of every branch's input
        :param branches: Each ``(batch, in_features - d_shared)``
        :return: One ``(n_members, batch, out_features)`` per branch
        """
        n_shared = shared.shape[-1]
        for branch in branches:
            if n_shared + branch.shape[-1] != self.in_features:
                raise ValueError(
                    f"inputs have {n_shared + branch.shape[-1]} features in all, the layer expects {self.in_features}"
                )
        shared_rows, branch_rows = self.weight.split([n_shared, self.in_features - n_shared], dim=1)
        base = th.baddbmm(self.bias, shared.unsqueeze(0).expand(self.n_members, *shared.shape), shared_rows)
        return tuple(th.baddbmm(base, b.unsqueeze(0).expand(self.n_members, *b.shape), branch_rows) for b in branches)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class BatchedMLP(nn.Module):
    """
    ``n_members`` MLPs of the same shape that read the same input, evaluated together.

    :param n_members: Number of independent networks (the number of critics)
    :param input_dim: Input size
    :param output_dim: Output size of each network
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation after each hidden layer
    """

    def __init__(
        self,
        n_members: int,
        input_dim: int,
        output_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.n_members = n_members
        sizes = [input_dim, *net_arch]
        layers: list[nn.Module] = []
        for in_dim, out_dim in itertools.pairwise(sizes):
            layers += [BatchedLinear(n_members, in_dim, out_dim), activation_fn()]
        layers.append(BatchedLinear(n_members, sizes[-1], output_dim))
        self.layers = nn.Sequential(*layers)

    def forward(self, *inputs: th.Tensor) -> th.Tensor:
        """
        :param inputs: Shared inputs ``(batch, d_k)`` whose sizes add up to ``input_dim``
            (for a critic: the observation features and the actions)
        :return: ``(batch, n_members, output_dim)``
        """
        first, *rest = self.layers
        out = first.forward_split(inputs)
        for layer in rest:
            out = layer(out)
        return out.transpose(0, 1)

    def forward_branches(self, shared: th.Tensor, branches: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        """
        The networks on ``(shared, b)`` for each ``b`` in ``branches``, the first layer's product with
        ``shared`` computed once (:meth:`BatchedLinear.forward_branches`).

        :return: One ``(batch, n_members, output_dim)`` per branch
        """
        first, *rest = self.layers
        outs = []
        for out in first.forward_branches(shared, branches):
            for layer in rest:
                out = layer(out)
            outs.append(out.transpose(0, 1))
        return tuple(outs)
