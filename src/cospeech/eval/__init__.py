"""Evaluation (paper §V): metrics, protocol, report."""
