"""The top-level layout the design card fixes imports as one distribution."""

import importlib

import pytest


@pytest.mark.parametrize("name", ["sigma", "sigma.grid", "sigma.interop", "robots", "robots.mecanum", "scenes",
                                  "hw_bridge"])
def test_packages_import_and_say_what_they_are(name):
    module = importlib.import_module(name)
    assert module.__doc__ and len(module.__doc__.strip()) > 20
