"""StepNet: a non-causal dilated residual 1-D conv net that labels every time step of a motion
stream with class logits, a defect severity (cm) and log IRI (log m/km).

No normalisation layers: an optional step mask zeroes the hidden state outside each sequence,
so a padded batch gives every sequence exactly the output it gets alone.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class _Block(nn.Module):
    """h + pointwise(dropout(gelu(dilated conv(h))))."""

    def __init__(self, width: int, dilation: int, kernel: int, dropout: float):
        super().__init__()
        self.conv = nn.Conv1d(width, width, kernel, dilation=dilation, padding=dilation * (kernel - 1) // 2)
        self.mix = nn.Conv1d(width, width, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.mix(self.drop(F.gelu(self.conv(h))))


class StepNet(nn.Module):
    """Non-causal dilated residual 1-D conv net: per-step class logits, severity (cm) and log IRI."""

    def __init__(self, n_inputs: int, n_classes: int = 4, width: int = 32,
                 dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32), kernel: int = 3, dropout: float = 0.1):
        super().__init__()
        if kernel < 1 or kernel % 2 == 0:
            raise ValueError(f"kernel: {kernel} must be odd and positive (a 'same' conv needs a centre tap)")
        if n_inputs < 1 or n_classes < 1 or width < 1 or not dilations or min(dilations) < 1:
            raise ValueError("StepNet needs n_inputs, n_classes, width and dilations of at least 1")
        self.hparams = {"n_inputs": int(n_inputs), "n_classes": int(n_classes), "width": int(width),
                        "dilations": [int(d) for d in dilations], "kernel": int(kernel)}
        self.n_classes = int(n_classes)
        self.inp = nn.Conv1d(n_inputs, width, 1)
        self.blocks = nn.ModuleList(_Block(width, d, kernel, dropout) for d in dilations)
        self.head = nn.Conv1d(width, n_classes + 2, 1)  # logits, severity, log IRI

    @property
    def radius(self) -> int:
        """Steps on each side that can influence one output step (half the receptive field)."""
        return (self.hparams["kernel"] - 1) // 2 * sum(self.hparams["dilations"])

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None):
        """x (B, C, T) float32; mask (B, T) bool, True inside each sequence (None: all steps).
        Returns logits (B, K, T), severity_cm (B, T) >= 0 and log_iri (B, T) (log m/km)."""
        m = None if mask is None else mask.unsqueeze(1).to(x.dtype)
        h = self.inp(x)
        for block in self.blocks:
            h = block(h if m is None else h * m)
        out = self.head(h)
        k = self.n_classes
        return out[:, :k], F.softplus(out[:, k]), out[:, k + 1]


class Ensemble(nn.Module):
    """Members trained from different seeds. Returns the log of their mean class probabilities
    (a softmax of it is that mean), their mean severity (cm) and mean log IRI."""

    def __init__(self, members: list[StepNet]):
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one member")
        self.members = nn.ModuleList(members)
        self.n_classes = members[0].n_classes

    @property
    def radius(self) -> int:
        return max(m.radius for m in self.members)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None):
        outs = [m(x, mask) for m in self.members]
        probs = torch.stack([torch.softmax(lg, dim=1) for lg, _, _ in outs]).mean(dim=0)
        severity = torch.stack([s for _, s, _ in outs]).mean(dim=0)
        log_iri = torch.stack([r for _, _, r in outs]).mean(dim=0)
        return torch.log(probs.clamp_min(1e-12)), severity, log_iri
