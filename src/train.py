"""Train MVSMamba: `python src/train.py [aggregation=dm_sdm] [data=synthetic] [trainer=cpu] [key=value ...]`
(installed: `mvsmamba-train ...`; mvsmamba.training.entry_points)."""
from mvsmamba.training.entry_points import train_main

if __name__ == "__main__":
    train_main()
