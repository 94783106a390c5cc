"""Percentile exponential moving average (PEMA) return normaliser.

Appendix "Using PEMA" of the paper (after DreamerV3): the actor's advantage is divided by
``max(1, S)`` with ``S = EMA(Per(G, 95)) - EMA(Per(G, 5))``, decay 0.99. As in DreamerV3 both
percentiles are tracked by their own EMA, which starts at 0 (no bias correction), and the lower
one is also exposed as an offset.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ReturnNormalizer"]


class ReturnNormalizer(nn.Module):
    """EMA of the 5th and 95th percentiles of lambda-returns (PEMA).

    ``update`` does ``low <- decay * low + (1 - decay) * Per(R, 5)`` (same for ``high`` with the
    95th percentile); ``scale = max(1, high - low)``; ``normalize(x) = (x - low) / scale``. The
    state lives in buffers, so it is saved and restored by ``state_dict``.

    :param decay: EMA decay (0.99 in the paper and DreamerV3).
    :param low_quantile: lower percentile as a fraction (0.05).
    :param high_quantile: upper percentile as a fraction (0.95).
    :param min_scale: floor of the scale (1.0: returns with a small spread are not magnified).
    """

    low: torch.Tensor
    high: torch.Tensor

    def __init__(
        self,
        decay: float = 0.99,
        low_quantile: float = 0.05,
        high_quantile: float = 0.95,
        min_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"decay must be in [0, 1), got {decay}")
        if not 0.0 <= low_quantile < high_quantile <= 1.0:
            raise ValueError(
                f"need 0 <= low_quantile < high_quantile <= 1, got {low_quantile}, {high_quantile}"
            )
        if min_scale <= 0.0:
            raise ValueError(f"min_scale must be positive, got {min_scale}")
        self.decay = decay
        self.low_quantile = low_quantile
        self.high_quantile = high_quantile
        self.min_scale = min_scale
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))

    @torch.no_grad()
    def update(self, returns: torch.Tensor) -> None:
        """Fold the percentiles of one batch of returns into the EMAs.

        :param returns: tensor of any shape (flattened); gradients are not tracked.
        """
        flat = returns.detach().reshape(-1).to(self.low.dtype).to(self.low.device)
        if flat.numel() == 0:
            raise ValueError("ReturnNormalizer.update needs at least one return")
        qs = torch.tensor([self.low_quantile, self.high_quantile], dtype=flat.dtype, device=flat.device)
        q_low, q_high = torch.quantile(flat, qs)
        self.low.mul_(self.decay).add_((1.0 - self.decay) * q_low)
        self.high.mul_(self.decay).add_((1.0 - self.decay) * q_high)

    @property
    def offset(self) -> torch.Tensor:
        """Current offset ``EMA(Per(R, 5))`` (0-d tensor)."""
        return self.low.clone()

    @property
    def scale(self) -> torch.Tensor:
        """Current scale ``max(min_scale, EMA(Per95) - EMA(Per5))`` (0-d tensor)."""
        return torch.clamp(self.high - self.low, min=self.min_scale)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - offset) / scale``; differentiable in ``x``, the statistics are constants.

        For advantages ``(R - v) / scale`` the offset cancels, so ``normalize(R) - normalize(v)``
        equals the paper's ``PEMA(G, f(v))``.

        :param x: tensor of any shape.
        :return: tensor of the same shape.
        """
        return (x - self.low) / self.scale

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Alias of :meth:`normalize`."""
        return self.normalize(x)
