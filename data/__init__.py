"""The data ridelog ships: scenarios, estimator settings and the paper's tables (read with importlib.resources)."""
