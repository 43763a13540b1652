"""Names a package loads on first use (PEP 562), for calib and reconstruct: a command that needs one of them does
not import the rest (their solvers, OpenCV, scipy: issue 26 point 6, benchmarks/cli_bench.py --small)."""

import importlib


def lazy_exports(package, table, namespace):
    """`__getattr__` and `__dir__` for the package named `package`, whose public names `table` maps to the
    private module (".name" relative to the package) that defines each; `namespace` is the package's globals(),
    where a loaded name is stored so that later lookups do not come back here."""

    def __getattr__(name):
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted({n for n in namespace if not n.startswith("_")} - {"TYPE_CHECKING"} | set(table))

    return __getattr__, __dir__
