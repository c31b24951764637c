"""The first-party plugins use handctl as a third party is told it may (docs/plugins.md §6).

The guide's table of what a plugin may import is read from the guide itself, so the table,
handctl's modules and the plugins' imports cannot drift apart unseen: every name it lists
must exist, the example package may use nothing else, and every ``handctl`` import of
plugins/handctl-keyboard, -voice and -glove, their commands included, must be in it: they
are written as a third party would write theirs.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
GUIDE = ROOT / "docs" / "plugins.md"
PLUGINS = ROOT / "plugins"
FIRST_PARTY = ["handctl-keyboard", "handctl-voice", "handctl-glove"]


def public_api() -> dict[str, set[str]]:
    """The guide's section 6 table: module -> the names it lists (signatures dropped)."""
    section = GUIDE.read_text().split("## 6. What a plugin may import", 1)[1].split("\n## ")[0]
    api: dict[str, set[str]] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not cells[0].startswith("`handctl"):
            continue
        # `open_backend(name, profile, options=None)` lists open_backend.
        names = {item.split("(")[0].strip() for item in re.findall(r"`([^`]+)`", cells[1])}
        api[cells[0].strip("`")] = names
    return api


def handctl_imports(source: str) -> set[tuple[str, str]]:
    """Every (module, name) a Python source imports from handctl (``import handctl.x``: the
    module with name ``*``), at top level, in functions or under TYPE_CHECKING alike."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "handctl" or node.module.startswith("handctl."):
                found |= {(node.module, alias.name) for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {
                (alias.name, "*")
                for alias in node.names
                if alias.name == "handctl" or alias.name.startswith("handctl.")
            }
    return found


def test_the_guide_lists_the_modules_a_plugin_needs() -> None:
    api = public_api()
    # The modules the guide's own sections use must be in its table.
    for module in ("handctl.modality", "handctl.hardware.base", "handctl.plugins"):
        assert module in api
    assert {"Modality", "ModalityContext", "run_modality"} <= api["handctl.modality"]
    assert "describe" in api["handctl.plugins"]


@pytest.mark.parametrize("module", sorted(public_api()))
def test_every_name_the_guide_lists_exists(module: str) -> None:
    mod = importlib.import_module(module)
    missing = sorted(n for n in public_api()[module] if not hasattr(mod, n))
    assert missing == [], f"docs/plugins.md §6 lists {module}.{missing}, which it lacks"


def test_the_guide_example_imports_only_the_plugin_api() -> None:
    api = public_api()
    blocks = re.findall(r"^```python\n(.*?)^```", GUIDE.read_text(), re.M | re.S)
    used = set().union(*(handctl_imports(b) for b in blocks))
    assert used, "the guide's examples import nothing from handctl?"
    outside = sorted((m, n) for m, n in used if n not in api.get(m, set()))
    assert outside == []


@pytest.mark.parametrize("plugin", FIRST_PARTY)
def test_first_party_plugins_import_only_the_plugin_api(plugin: str) -> None:
    api = public_api()
    files = sorted(p for p in (PLUGINS / plugin).rglob("*.py") if "egg-info" not in str(p))
    assert files
    unlisted = []
    for path in files:
        rel = path.relative_to(PLUGINS).as_posix()
        used = handctl_imports(path.read_text(encoding="utf-8"))
        outside = {(m, n) for m, n in used if n not in api.get(m, set())}
        unlisted += [f"{rel}: from {m} import {n}" for m, n in sorted(outside)]
        private = [f"{rel}: {m}.{n}" for m, n in used if n.startswith("_") or "._" in m]
        assert private == [], "a private handctl name: no plugin may import it"
    assert unlisted == [], (
        "imports outside docs/plugins.md §6: use the plugin API, or document the name there"
    )
