"""Benchmarks that answer the paper and the users (``python -m benchmarks.all``, ``docs/benchmarks.md``).

Ours beside its peers, accuracy, the stimulus's and the presenter's costs, scale and failures;
the GL-tuning tools are in ``benchmarks.dev``.
"""
