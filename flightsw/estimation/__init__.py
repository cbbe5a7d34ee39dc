"""On-board attitude estimation: the MEKF's kernels and the reference-vector models."""
