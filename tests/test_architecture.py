"""The package's import directions (docs/architecture.md): what each room of src/mvsmamba may import, read from the
source itself (imports inside functions included), and no loose modules at the package's top."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "mvsmamba"
#: room -> the rooms and frameworks it may import ("*": anything); frameworks in <angle brackets>
ALLOWED = {
    "ssm": set(),
    "models": {"ssm", "utils"},
    "metrics": set(),
    "utils": {"<omegaconf>"},
    "runs": {"ssm", "utils", "<hydra>", "<omegaconf>", "<lightning>"},
    "data": {"utils", "<lightning>"},
    "fusion": {"data", "utils"},
    "evaluation": {"data", "fusion", "utils"},
    "visualization": {"data", "evaluation", "fusion"},
    "checkpoints": {"models", "runs", "<hydra>", "<omegaconf>"},
    "synthetic": {"data", "evaluation", "fusion", "utils"},
    "pretrained": {"checkpoints", "data", "synthetic", "utils"},
    "photos": {"data", "fusion", "utils", "visualization"},
    "training": {"ssm", "models", "metrics", "utils", "runs", "data", "fusion", "evaluation", "visualization",
                 "checkpoints", "pretrained", "photos", "<hydra>", "<lightning>", "<omegaconf>"},
    "tools": {"*"},
}
FRAMEWORKS = ("lightning", "hydra", "omegaconf")


def imports_of(room: str) -> dict[str, set[str]]:
    """{file: the other rooms and frameworks it imports}."""
    found = {}
    for path in sorted((PACKAGE / room).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            modules = ([node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                       else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            for module in modules:
                parts = module.split(".")
                if parts[0] == "mvsmamba" and len(parts) > 1 and parts[1] != room:
                    names.add(parts[1])
                elif parts[0] in FRAMEWORKS:
                    names.add(f"<{parts[0]}>")
        found[str(path.relative_to(PACKAGE))] = names
    return found


def test_every_room_is_listed_and_the_top_holds_no_modules():
    rooms = {p.name for p in PACKAGE.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))}
    assert rooms == set(ALLOWED)
    assert sorted(p.name for p in PACKAGE.glob("*.py")) == ["__init__.py"]


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_a_room_imports_only_what_it_may(room):
    if "*" in ALLOWED[room]:
        pytest.skip(f"{room} may import every room")
    wrong = {path: sorted(names - ALLOWED[room]) for path, names in imports_of(room).items() if names - ALLOWED[room]}
    assert not wrong, f"{room} may import only {sorted(ALLOWED[room])}: {wrong}"


def test_the_rooms_stand_on_floors_no_arrow_runs_up_and_none_comes_back():
    """The allowed imports form no circle: every room stands above all the rooms it may import (the house's draw)."""
    rooms = {room: {r for r in allowed if not r.startswith("<")} for room, allowed in ALLOWED.items()}
    rooms = {room: (set(ALLOWED) - {room} if "*" in allowed else allowed) for room, allowed in rooms.items()}
    floor, placed = {}, set()
    while len(placed) < len(rooms):
        ready = [room for room, below in rooms.items() if room not in placed and below <= placed]
        assert ready, f"the allowed imports run in a circle among {sorted(set(rooms) - placed)}"
        for room in ready:
            floor[room] = 1 + max((floor[r] for r in rooms[room]), default=-1)
        placed |= set(ready)
    assert floor["ssm"] == 0 and floor["tools"] == max(floor.values())
