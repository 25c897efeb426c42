"""The road-condition classifier: network, training, metrics, checkpoints, prediction.

Works on plain DataFrames of window features (``features.windows``'s columns, given by
name); it never imports ``sim`` or ``features``.
"""
