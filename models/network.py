"""RoadNet: a 1-D CNN over the window's traces (a_z, pitch rate, roll rate) and an MLP
over its scalar features, joined into one classification head (smooth, rough, bump,
pothole)."""

from __future__ import annotations

import torch
from torch import nn


class RoadNet(nn.Module):
    def __init__(self, n_scalars: int, n_channels: int = 1, n_classes: int = 4, width: int = 32,
                 dropout: float = 0.2):
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv1d(n_channels, width // 2, 5, padding=2), nn.BatchNorm1d(width // 2), nn.ReLU(),
            nn.Conv1d(width // 2, width, 5, padding=2, stride=2), nn.BatchNorm1d(width), nn.ReLU(),
            nn.Conv1d(width, width, 5, padding=2, stride=2), nn.BatchNorm1d(width), nn.ReLU(),
        )
        self.mlp = nn.Sequential(nn.Linear(n_scalars, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(3 * width, width), nn.ReLU(),
                                  nn.Linear(width, n_classes))

    def forward(self, scalars: torch.Tensor, trace: torch.Tensor) -> torch.Tensor:
        h = self.cnn(trace)
        pooled = torch.cat([h.mean(dim=2), h.amax(dim=2)], dim=1)
        return self.head(torch.cat([pooled, self.mlp(scalars)], dim=1))


class Ensemble(nn.Module):
    """Members trained from different seeds; returns the log of their mean class
    probabilities, so a softmax of the output is that mean."""

    def __init__(self, members: list[nn.Module]):
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, scalars: torch.Tensor, trace: torch.Tensor) -> torch.Tensor:
        probs = torch.stack([torch.softmax(m(scalars, trace), dim=1) for m in self.members]).mean(dim=0)
        return torch.log(probs.clamp_min(1e-12))
