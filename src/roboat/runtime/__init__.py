"""The runtime layer (reserved): clock, middleware adapter and nodes that put the same
controllers on real boats. Its place in the import contracts is fixed in pyproject.toml."""
