"""Train MVSMamba: `python src/train.py [aggregation=dm_sdm] [data=synthetic] [trainer=cpu] [key=value ...]`."""
import hydra
from omegaconf import DictConfig

import mvsmamba.utils.resolvers  # noqa: F401  (registers the config resolvers)
from mvsmamba.training.tasks import optimized_value, run, train


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    """The value of ``optimized_metric`` (for hparams_search=...), else None."""
    return run(lambda c: optimized_value(train(c), c.get("optimized_metric")), cfg)


if __name__ == "__main__":
    main()
