"""Evaluate a checkpoint: `python src/eval.py ckpt_path=... [data=...]`."""
import hydra
from omegaconf import DictConfig

# the config resolvers (the run's folder among them); light, unlike the task, which `--help` never imports
from mvsmamba.utils import resolvers


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    # a sweep job in another process gets this function by value: naming the resolvers here makes that process
    # import them before Hydra resolves the job's folder
    resolvers.register()
    from mvsmamba.training.tasks import evaluate, run

    run(evaluate, cfg)


if __name__ == "__main__":
    import sys
    from pathlib import Path

    from mvsmamba.training.help import print_help_if_asked  # Hydra's listing of every group's options is slow

    if not print_help_if_asked("eval", sys.argv[1:], Path(__file__).resolve().parent.parent / "conf"):
        main()
