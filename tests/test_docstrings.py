"""The Examples sections of the public API run as written (from the project folder)."""

from __future__ import annotations

import doctest
import importlib
import os

import pytest

from tests.conftest import ROOT

MODULES = ["rvegen.packing", "rvegen.scene", "rvegen.pipeline", "rvegen.sequential.bed",
           "rvegen.distributions", "rvegen.analysis", "rvegen.verify"]


@pytest.mark.parametrize("name", MODULES)
def test_examples_in_docstrings(name, monkeypatch):
    monkeypatch.chdir(ROOT)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
    assert os.getcwd() == str(ROOT)
