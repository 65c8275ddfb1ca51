"""Evaluate a checkpoint: `python src/eval.py ckpt_path=... [data=...]`."""
import hydra
from omegaconf import DictConfig

import mvsmamba.utils.resolvers  # noqa: F401  (registers the config resolvers)
from mvsmamba.training.tasks import evaluate, run


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    run(evaluate, cfg)


if __name__ == "__main__":
    main()
