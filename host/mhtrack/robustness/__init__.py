"""Robustness by machine learning (thesis chapter 4): modality fusion weights."""
