"""Judging inference and policies: accuracy metrics, closed-loop mission evaluation, the
scenario check and the figures (docs/results.md)."""
