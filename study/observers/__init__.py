"""Simulated observers that answer trials as the paper's participants might (``simulate``)."""
