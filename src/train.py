"""Train MVSMamba: `python src/train.py [aggregation=dm_sdm] [data=synthetic] [trainer=cpu] [key=value ...]`."""
import hydra
from omegaconf import DictConfig

# the config resolvers (the run's folder among them); light, unlike the task, which `--help` never imports
from mvsmamba.utils import resolvers


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    """The value of ``optimized_metric`` (for hparams_search=...), else None."""
    # a sweep job in another process (joblib, submitit) gets this function by value: naming the resolvers here
    # makes that process import them before Hydra resolves the job's folder
    resolvers.register()
    from mvsmamba.training.tasks import optimized_value, run, train

    return run(lambda c: optimized_value(train(c), c.get("optimized_metric")), cfg)


if __name__ == "__main__":
    import sys
    from pathlib import Path

    from mvsmamba.training.help import print_help_if_asked  # Hydra's listing of every group's options is slow

    if not print_help_if_asked("train", sys.argv[1:], Path(__file__).resolve().parent.parent / "conf"):
        main()
