"""Backends: where module outputs come from (simulator, recording, model server)."""
