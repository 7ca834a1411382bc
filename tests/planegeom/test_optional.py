"""planegeom.optional: a missing optional package names what needs it and the extra that installs it."""

import pytest

from planegeom.optional import import_optional


def test_present_and_missing_packages():
    assert import_optional("json", "render", "a test").dumps([1]) == "[1]"
    with pytest.raises(ImportError, match=r"drawing needs no_such_package_xyz: pip install 'planegeom\[plot\]'"):
        import_optional("no_such_package_xyz", "plot", "drawing")
