"""Shared pieces of the RoMa parity-fixture generators (make_roma_*fixture*.py)."""

from __future__ import annotations

import torch
import torch.nn as nn

# Ranges of the random BatchNorm parameters and running statistics: far enough from the identity
# (weight 1, bias 0, mean 0, var 1) that a BatchNorm folded wrongly, or not at all, shows.
BN_WEIGHT = (0.5, 1.5)
BN_BIAS = (-0.3, 0.3)
BN_MEAN = (-0.3, 0.3)
BN_VAR = (0.5, 2.0)


def randomize_batchnorm_(m: nn.BatchNorm2d, g: torch.Generator) -> None:
    """Draws m's affine parameters and running statistics from `g` (in place, in this order)."""
    with torch.no_grad():
        m.weight.uniform_(*BN_WEIGHT, generator=g)
        m.bias.uniform_(*BN_BIAS, generator=g)
        m.running_mean.uniform_(*BN_MEAN, generator=g)
        m.running_var.uniform_(*BN_VAR, generator=g)
