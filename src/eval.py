"""Evaluate a checkpoint: `python src/eval.py ckpt_path=... [data=...]` (installed: `mvsmamba-eval ...`;
mvsmamba.training.entry_points)."""
from mvsmamba.training.entry_points import eval_main

if __name__ == "__main__":
    eval_main()
