"""Results: the log of a run (Result, Parquet), run folders, manifests and owned, atomic outputs."""
