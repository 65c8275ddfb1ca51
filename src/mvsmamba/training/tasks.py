"""What the entry points run, by the names they had before the split: training (:mod:`.fit`), evaluation
(:mod:`.evaluate`) and how a task ends (:mod:`.errors`). For the modules outside training/ that still import them
from here (tools.memory_soak's ``build``); new code imports from the modules themselves."""
from mvsmamba.training.errors import run
from mvsmamba.training.evaluate import evaluate
from mvsmamba.training.fit import build, optimized_value, train

__all__ = ["build", "evaluate", "optimized_value", "run", "train"]
