"""Learning policies from labels: datasets from the observation tables, the MLP imitator
and the policy as an MLflow model (docs/design.md)."""
