"""A network's parameters as views of one flat tensor, and their gradients as views of another.

A DQN update on a small MLP touches six tensors of a few thousand numbers each. On a CPU, torch's
per-tensor work then costs about as much as the arithmetic: ``clip_grad_norm_`` takes a norm per
tensor and groups them by device, the optimizer loops over its list, ``zero_grad`` frees each
gradient and backward allocates it again. With every parameter a view of one flat tensor,
clipping is one norm and one multiply, fused Adam is one pass, zeroing is one fill and a Polyak
(or hard) target update is one ``lerp_``. The module's ``forward``, ``state_dict`` and
``load_state_dict`` are unchanged: the parameters keep their names and shapes, in place.
"""

from __future__ import annotations

import torch
import torch.nn as nn


class FlatParameters:
    """Every parameter of ``module`` becomes a view of :attr:`param`; with ``grad=True`` its
    gradient becomes a view of :attr:`grad`, which backward accumulates into in place.

    Hand :attr:`param` to the optimizer and call :meth:`zero_grad` instead of the optimizer's
    or the module's ``zero_grad`` (those set gradients to ``None``, which would detach them from
    the flat buffer; :meth:`zero_grad` re-attaches the flat one). The numbers are those of the
    per-tensor version: backward adds each gradient to zeros, Adam is elementwise, and
    :meth:`clip_grad_norm_` multiplies by exactly 1 when the norm is within bounds (above it
    only the norm's rounding differs: one sum of squares instead of a norm of norms).

    Example:
        >>> net = nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2))
        >>> flat = FlatParameters(net)
        >>> flat.param.shape, net[0].weight.data_ptr() == flat.param.data_ptr()
        (torch.Size([26]), True)
        >>> opt = torch.optim.Adam([flat.param], lr=1e-3)
        >>> flat.zero_grad(); net(torch.ones(1, 3)).sum().backward()
        >>> bool(flat.grad.abs().sum() > 0), net[2].bias.grad.data_ptr() > flat.grad.data_ptr()
        (True, True)
    """

    def __init__(self, module: nn.Module, grad: bool = True) -> None:
        named = list(module.named_parameters())
        if not named:
            raise ValueError("the module has no parameters to flatten")
        first = named[0][1]
        for name, p in named:
            if p.dtype != first.dtype or p.device != first.device:
                raise ValueError(
                    f"every parameter must share one dtype and device to be flattened: {name} is "
                    f"{p.dtype} on {p.device}, {named[0][0]} is {first.dtype} on {first.device}"
                )
        data = torch.cat([p.detach().reshape(-1) for _, p in named])
        self.param = nn.Parameter(data, requires_grad=grad)
        self.grad: torch.Tensor | None = torch.zeros_like(data) if grad else None
        offset = 0
        for name, p in named:
            n = p.numel()
            view = nn.Parameter(self.param.data[offset : offset + n].view_as(p), p.requires_grad)
            if self.grad is not None:
                view.grad = self.grad[offset : offset + n].view_as(p)
            owner_name, _, attr = name.rpartition(".")
            setattr(module.get_submodule(owner_name), attr, view)
            offset += n
        self.param.grad = self.grad

    def zero_grad(self) -> None:
        """Zero the flat gradient, which every parameter's ``.grad`` views."""
        if self.grad is None:
            raise RuntimeError("these parameters were flattened without gradients")
        self.grad.zero_()
        self.param.grad = self.grad  # in case an optimizer's zero_grad set it to None

    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """``torch.nn.utils.clip_grad_norm_`` on the flat gradient: scale it by
        ``min(1, max_norm / (norm + 1e-6))``; returns the norm before scaling.

        On the CPU a gradient within bounds is left as it is rather than multiplied by exactly 1
        (the same numbers): a multiply over the whole flat gradient is one of the few ops of an
        update big enough to be split across threads, and on busy cores waiting for the second
        thread cost more than the update's arithmetic. A NaN norm still scales by NaN.
        """
        if self.grad is None:
            raise RuntimeError("these parameters were flattened without gradients")
        norm = torch.linalg.vector_norm(self.grad)
        coef = max_norm / (norm + 1e-6)
        if self.grad.device.type != "cpu":  # no host sync on an accelerator
            self.grad.mul_(torch.clamp(coef, max=1.0))
        elif not coef.item() >= 1.0:
            self.grad.mul_(coef)
        return norm

    @torch.no_grad()
    def lerp_(self, source: FlatParameters, weight: float) -> None:
        """Move these parameters toward ``source``'s: ``θ ← θ + weight·(θ_source − θ)`` (a copy
        at ``weight`` 1, exactly), the target network update."""
        if source.param.shape != self.param.shape:
            raise ValueError(
                f"cannot lerp {tuple(self.param.shape)} parameters toward "
                f"{tuple(source.param.shape)}: the networks differ"
            )
        self.param.lerp_(source.param, weight)
