"""Evaluation: the paper's reference tables and the ablation report."""
