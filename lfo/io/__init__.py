"""The io layer: the only code that touches files (MCAP, parquet, JSON, paths)."""
