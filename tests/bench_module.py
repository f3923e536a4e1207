"""Import a script of bench/ as a module for its tests (bench/ is not a package)."""

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / 'bench'


def bench_module(name: str):
    """bench/<name>.py, executed as the module `name`."""
    spec = importlib.util.spec_from_file_location(name, BENCH / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
