"""Benchmarks: bpc explore vs SPIN and BPpy (``python -m bench``), and hand-built model tables."""
