"""Every docstring example of every module of bgc runs and is true (one case per module).

The modules are found under their installed names (``bgc.bondgraph.loader``, not
``bondgraph.loader``): pyproject.toml maps the packages ``bgc.bondgraph``, ``bgc.codegen`` and
``bgc.synthesis`` to the folders ``bondgraph/``, ``codegen/`` and ``synthesis/``, so collecting
those folders directly would import each module a second time under another name. The
packages are the ones pyproject.toml lists; each is walked with :func:`pkgutil.walk_packages`.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import tomllib

import pytest

from .conftest import ROOT


def _packages() -> list[str]:
    with (ROOT / "pyproject.toml").open("rb") as handle:
        return list(tomllib.load(handle)["tool"]["setuptools"]["packages"])


def _modules() -> list[str]:
    names = set()
    for package in _packages():
        names.add(package)
        module = importlib.import_module(package)
        names.update(info.name for info in pkgutil.walk_packages(module.__path__, package + "."))
    return sorted(names)


MODULES = _modules()


def test_every_package_is_walked():
    assert {"bgc", "bgc.bondgraph", "bgc.codegen", "bgc.synthesis"} <= set(MODULES)
    assert {"bgc.cli", "bgc.bondgraph.loader", "bgc.codegen.c_module", "bgc.synthesis.lti"} <= set(
        MODULES
    )
    examples = sum(
        len(test.examples)
        for name in MODULES
        for test in doctest.DocTestFinder().find(importlib.import_module(name), name)
    )
    assert examples >= 40  # a module's examples are not silently lost
    # these modules' examples document functions that tests/test_cell_parameters.py tests
    for name in (
        "bondgraph.generators",
        "bondgraph.plant",
        "bondgraph.residuals",
        "bondgraph.intervals",
        "codegen.text",
        "codegen.kernels",
    ):
        tests = doctest.DocTestFinder().find(importlib.import_module(f"bgc.{name}"))
        assert any(test.examples for test in tests), name


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    failures: list[str] = []
    for test in finder.find(module, name):
        runner.run(test, out=failures.append)
    if failures:
        pytest.fail("".join(failures), pytrace=False)
