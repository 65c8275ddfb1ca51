"""Reading notebooks for their tests."""
from __future__ import annotations

import json
from pathlib import Path


def code_cells(path: Path) -> list[tuple[str, list[str]]]:
    """(source, tags) of every code cell of the notebook at ``path``, in order."""
    return [("".join(c["source"]), c["metadata"].get("tags", [])) for c in json.loads(path.read_text())["cells"]
            if c["cell_type"] == "code"]
