"""Code generation: the JSON and Markdown reports, the in-process residuals and the generated
residual modules.

:func:`load_c` compiles and binds a folder's generated C (see :mod:`bgc.codegen.c_loader`);
:func:`load_python` imports a folder's generated numpy module by path.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

from .c_loader import CompileError, CResidualError, generated_file, load_c


def load_python(outdir: str | Path, name: str | None = None) -> ModuleType:
    """Import the generated ``<name>_residuals.py`` of ``outdir`` by path (``importlib``; no
    ``sys.path`` editing, no change of directory).

    Raises
    ------
    FileNotFoundError
        When the folder holds no (or more than one, without ``name``) generated module.
    """
    path = generated_file(Path(outdir), name, ".py")
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


__all__ = ["CResidualError", "CompileError", "load_c", "load_python"]
