"""The study layer: scenario files, the paper's experiments and campaigns (sweeps)."""
