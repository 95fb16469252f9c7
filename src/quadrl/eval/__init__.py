"""Experiments: the protocol, metrics, maps, figures and the report."""
