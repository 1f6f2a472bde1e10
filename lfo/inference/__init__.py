"""Inferring the controller from observations: the IMM filter bank, its safety-filtered
motion models, labelling of recorded missions and the fig. 4 validation (docs/inference.md)."""
