"""Reproducibility: host classes at work, artefact hashes compared, the reference check."""
