"""The dissertation's experiments as a benchmark suite: sweeps, the unknown-map stage, reports."""
