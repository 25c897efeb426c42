"""The per-step outputs of a trained net, whichever runtime computed them (torch-free)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: log(m/km): the IRI head's output is clipped here before the exp (an untrained head may say anything).
LOG_IRI_CLIP = (-5.0, 8.0)


@dataclass
class StepPrediction:
    """Per-step outputs: class probabilities (T, K), severity (T,) cm >= 0, IRI (T,) m/km."""

    probs: np.ndarray
    severity_cm: np.ndarray
    iri_m_km: np.ndarray


def iri_from_log(log_iri: np.ndarray) -> np.ndarray:
    """IRI (m/km) of the head's log IRI, clipped to LOG_IRI_CLIP first."""
    return np.exp(np.clip(log_iri, *LOG_IRI_CLIP))
