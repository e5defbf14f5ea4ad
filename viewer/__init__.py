"""Rerun recordings of a replay: time series, the camera's image plane, a 3-D scene, documents,
and a default blueprint (docs/viewer.md)."""
