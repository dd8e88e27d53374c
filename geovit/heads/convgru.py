"""RAFT's separable ConvGRU, the recurrent core of :class:`geovit.heads.RefinementHead`.

A horizontal GRU pass (kernels ``(1,k)``) then a vertical one (``(k,1)``): three convolutions
(z, r, q) each, the paper's "six convolutional layers"; hidden 128, k = 5 (REFERENCE.md
section 7).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["ConvGRUCell", "SepConvGRU"]


class ConvGRUCell(nn.Module):
    """One convolutional GRU update with a given kernel (one pass of :class:`SepConvGRU`).

    Equations (``[a, b]`` = channel concatenation)::

        z = sigmoid(conv_z([h, x]))
        r = sigmoid(conv_r([h, x]))
        q = tanh(conv_q([r * h, x]))
        h' = (1 - z) * h + z * q
    """

    def __init__(self, *, hidden_dim: int, input_dim: int, kernel_size: tuple[int, int]) -> None:
        super().__init__()
        padding = (kernel_size[0] // 2, kernel_size[1] // 2)  # odd kernels keep the grid size
        width = hidden_dim + input_dim
        self.conv_z = nn.Conv2d(width, hidden_dim, kernel_size, padding=padding)
        self.conv_r = nn.Conv2d(width, hidden_dim, kernel_size, padding=padding)
        self.conv_q = nn.Conv2d(width, hidden_dim, kernel_size, padding=padding)

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        """``h (B,hidden_dim,h,w)``, ``x (B,input_dim,h,w)`` -> new ``h`` of h's shape."""
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.conv_z(hx))
        r = torch.sigmoid(self.conv_r(hx))
        q = torch.tanh(self.conv_q(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * q


class SepConvGRU(nn.Module):
    """Separable ConvGRU: a horizontal GRU pass (kernels (1,k)) then a vertical one ((k,1)).

    Args:
        hidden_dim: hidden state width (128).
        input_dim: input width (context + motion features, 128 + 128).
        kernel_size: odd k of the (1,k) and (k,1) kernels (5).
    """

    def __init__(
        self, *, hidden_dim: int = 128, input_dim: int = 256, kernel_size: int = 5
    ) -> None:
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"SepConvGRU needs an odd kernel_size, got {kernel_size}")
        self.hidden_dim = hidden_dim
        self.input_dim = input_dim
        self.horizontal = ConvGRUCell(
            hidden_dim=hidden_dim, input_dim=input_dim, kernel_size=(1, kernel_size)
        )
        self.vertical = ConvGRUCell(
            hidden_dim=hidden_dim, input_dim=input_dim, kernel_size=(kernel_size, 1)
        )

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        """``h (B,hidden_dim,h,w)``, ``x (B,input_dim,h,w)`` -> updated ``h``."""
        return self.vertical(self.horizontal(h, x), x)
