"""After `mkdocs build`: every public name of flatport and its subpackages is in the API reference.

Reads the site's objects.inv (the inventory mkdocstrings writes: one line per documented object) and each
package's public names (its `__init__`'s names without a leading underscore, modules included). Exit 1 with
the missing names, one line.

    python .ci/check_reference.py build/site/objects.inv
"""

import importlib
import sys
import zlib
from pathlib import Path

PACKAGES = ("flatport", "flatport.calib", "flatport.reconstruct", "flatport.data_synth")


def documented(inventory):
    data = Path(inventory).read_bytes()
    for _ in range(4):  # the four header lines of a Sphinx inventory, version 2
        data = data[data.index(b"\n") + 1 :]
    return {line.split()[0] for line in zlib.decompress(data).decode().splitlines() if line.strip()}


def public_names():
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        for attr in sorted(dir(pkg)):  # dir, not vars: the names a package loads on first use too
            if not attr.startswith("_") and attr not in ("annotations",):
                yield f"{name}.{attr}"


def main(argv):
    have = documented(argv[1] if len(argv) > 1 else "build/site/objects.inv")
    missing = [n for n in public_names() if n not in have]
    if missing:
        print(f"check_reference: {len(missing)} public names not in the API reference: {', '.join(missing)}")
        return 1
    print(f"check_reference: all {sum(1 for _ in public_names())} public names are in the API reference")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
