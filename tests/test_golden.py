"""Golden files of the generated code for the example, with bgc's version masked.

The Python runtime (``codegen/runtime.py``) and the C runtime (``codegen/c_runtime/``) are
pasted verbatim into every module; they are source files of their own, so the golden modules
hold a marker in their place (the test checks that the runtime is there, unchanged), and the
digest and the runtime's version, which cover the runtimes' text, are masked.

These catch unintended changes of the generated text (its correctness is tested elsewhere:
against evalf(30), the in-process path, simulations and the C compiler). After an intended
change, regenerate them with ``BGC_UPDATE_GOLDEN=1 .venv/bin/python -m pytest
tests/test_golden.py`` and review the diff.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

import bgc
from bgc.codegen.c_interface import RUNTIME_TEXT
from bgc.codegen.python_module import RUNTIME
from bgc.pipeline import render, run

from .conftest import MODELS

GOLDEN = Path(__file__).with_name("golden")
NAME = "single_link_manipulator"
FILES = [f"{NAME}_residuals.py", f"{NAME}_residuals.h", f"{NAME}_residuals.c"]
PYTHON_RUNTIME = RUNTIME.read_text(encoding="utf-8").rstrip()
C_RUNTIME = RUNTIME_TEXT.rstrip()


def _masked(text: str) -> str:
    """bgc's version, the observer gain and its Lyapunov matrix P are masked, in Python and C.

    The gain L is not unique at the optimum of the LMI, so its digits differ between
    machines beyond any solver tolerance; tests/test_observer.py checks what is unique
    (gamma, mu) and the certificate, never L's digits.
    """
    text = re.sub(re.escape(f"bgc {bgc.__version__}"), "bgc <version>", text)
    text = text.replace(PYTHON_RUNTIME, "# <codegen/runtime.py, verbatim>")
    text = text.replace(C_RUNTIME, "/* <codegen/c_runtime, verbatim> */")
    text = re.sub(r"the bgc C runtime [0-9a-f]{16} ", "the bgc C runtime <version> ", text)
    text = re.sub(r"^DIGEST = .*$", "DIGEST = <masked>", text, flags=re.M)
    text = re.sub(r'^(#define \w+_)(?<!GAIN_)DIGEST ".*"$', r"\1DIGEST <masked>", text, flags=re.M)
    text = re.sub(r"^(OBSERVER_GAIN|OBSERVER_P) = .*$", r"\1 = <masked>", text, flags=re.M)
    return re.sub(
        r"^(static const double \w+_(gain|lyapunov)_values\[\d+\]) = \{[^}]*\};$",
        r"\1 = { <masked> };",
        text,
        flags=re.M,
    )


@pytest.fixture(scope="module")
def files() -> dict[str, str]:
    return render(run(MODELS / f"{NAME}.yaml"), "all")


@pytest.mark.parametrize("file", FILES)
def test_generated_code_matches_the_golden_file(files, file):
    runtime = {".py": PYTHON_RUNTIME, ".c": C_RUNTIME}.get(Path(file).suffix, "")
    assert runtime in files[file]
    text = _masked(files[file])
    golden = GOLDEN / file
    if os.environ.get("BGC_UPDATE_GOLDEN"):
        golden.write_text(text, encoding="utf-8")
    assert golden.exists(), f"missing {golden}; run with BGC_UPDATE_GOLDEN=1"
    assert text == golden.read_text(encoding="utf-8"), (
        f"{file} differs from {golden}; if intended, regenerate (see the module docstring)"
    )
