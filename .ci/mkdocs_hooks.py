"""mkdocs hook: the installed package's layout for mkdocstrings' static reader.

flatport.calib, .reconstruct, .data_synth and .cli live in root folders mapped onto the package by setuptools'
package-dir (pyproject.toml), which griffe cannot see. Before the build, build/api/flatport/ is laid out as
the installed package: copies of the core's modules and of the four folders (copies, not links: griffe
resolves links back to the checkout, where flatport/ has no calib/). The reference is then read from the
sources, under the names users import.
"""

import shutil
from pathlib import Path

from mkdocs.plugins import event_priority

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("calib", "reconstruct", "data_synth", "cli")


# before mkdocstrings' own on_config, which drops handler paths that do not exist yet (a fresh clone has no
# build/: the first build then could not collect flatport.calib)
@event_priority(100)
def on_config(config, **kwargs):
    tree = ROOT / "build" / "api" / "flatport"
    shutil.rmtree(tree.parent, ignore_errors=True)
    tree.mkdir(parents=True)
    for entry in (ROOT / "flatport").iterdir():
        if entry.suffix in (".py", ".pyi") or entry.name == "py.typed":
            shutil.copy2(entry, tree / entry.name)
    for layer in LAYERS:
        shutil.copytree(ROOT / layer, tree / layer, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    return config
