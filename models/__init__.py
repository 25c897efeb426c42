"""The road-defect detector: a per-step temporal network, its training, checkpoints, the
rules that turn per-step probabilities into events, and detection metrics.

Works on plain DataFrames of step sequences (``features.steps``'s columns, given by name);
it never imports ``sim``, ``features`` or ``pipeline``.
"""
