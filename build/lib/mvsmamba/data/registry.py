"""Name -> data-set class registry (``@register_dataset("dtu")``)."""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["DATASETS", "register_dataset", "get_dataset"]

DATASETS: dict[str, type] = {}


def register_dataset(name: str) -> Callable[[type], type]:
    """Class decorator registering a data set under ``name``; a name taken by another class is an error."""

    def decorate(cls: type) -> type:
        known = DATASETS.get(name)
        # A re-imported module (e.g. autoreload) re-registers the same class under the same name: allowed.
        if known is not None and (known.__module__, known.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ValueError(f"dataset name {name!r} is already registered to {known.__module__}.{known.__qualname__}")
        DATASETS[name] = cls
        return cls

    return decorate


def get_dataset(name: str) -> type:
    """The class registered as ``name``; an unknown name raises KeyError listing the known ones."""
    try:
        return DATASETS[name]
    except KeyError:
        raise KeyError(f"unknown dataset {name!r}; known: {', '.join(sorted(DATASETS)) or '(none)'}") from None
