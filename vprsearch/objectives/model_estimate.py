"""What a model will cost before it is built: its parameters and a trial's training memory.

The pre-run check used to build the model for real, which for ``--set width=100000``
allocates hundreds of GB before it can say anything. Here the model is built on
PyTorch's ``meta`` device (shapes, no storage), which runs the model's own constructor
and its own checks, then one forward pass of a single image on ``meta`` with a hook on
every leaf module sums the numbers the layers output. The estimate of a training step
is then

    train_bytes = 16 P + 2 * 4 A B

with P parameters (fp32 weights, their gradients and AdamW's two moments: 4 numbers of
4 bytes each), A the numbers one image's forward pass outputs (each kept for the
backward pass, and its gradient made there: 2 x 4 bytes) and B the batch size. It is
an order of magnitude, not a profile; the limit it is held to (half this machine's
memory, ``limits.memory_limit``) is far from the shipped spaces (tens of MB).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

__all__ = ["ModelEstimate", "estimate_model"]


@dataclass(frozen=True)
class ModelEstimate:
    """A model's parameter count and the numbers one image's forward pass outputs (None:
    the forward pass could not run on ``meta``)."""

    params: int
    activations: int | None

    def train_bytes(self, batch_size: int) -> int:
        """The formula of the module docstring (activations unknown: parameters alone)."""
        return 16 * self.params + 8 * (self.activations or 0) * int(batch_size)


def _activations(model: nn.Module, image_size: tuple[int, int]) -> int | None:
    """Numbers output by every leaf module for one [1, 3, H, W] image, on ``meta``."""
    total = [0]

    def hook(_module: nn.Module, _inputs: Any, output: Any) -> None:
        for t in output if isinstance(output, (tuple, list)) else (output,):
            if isinstance(t, torch.Tensor):
                total[0] += t.numel()

    handles = [m.register_forward_hook(hook) for m in model.modules() if not list(m.children())]
    try:
        with torch.no_grad():
            model(torch.empty(1, 3, *image_size, device="meta"))
    except Exception:  # noqa: BLE001 - an operation without a meta kernel: the count stays unknown
        return None
    finally:
        for h in handles:
            h.remove()
    return total[0]


def estimate_model(name: str, config: dict[str, Any], image_size: tuple[int, int]) -> ModelEstimate:
    """Build model ``name`` from ``config`` on ``meta`` and count (see module docstring).

    The model's own checks raise as a real build would (ValueError, TypeError, KeyError);
    a build that fails only because an operation has no ``meta`` kernel raises
    ``NotImplementedError`` or ``RuntimeError``, which the caller may treat as unknown.
    """
    from ..vpr.build import build_model

    with torch.device("meta"):
        model = build_model(name, config, num_places=4)
    params = sum(p.numel() for p in model.parameters())
    return ModelEstimate(int(params), _activations(model, image_size))
