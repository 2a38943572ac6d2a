"""The red-team tests' two helpers: a case, and the check that it fails as it should."""

import pytest


def case(label, exc, names, call):
    """One red-team case: ``call()`` raises exactly ``exc`` naming every one of ``names``."""
    return pytest.param(call, exc, (names,) if isinstance(names, str) else names, id=label)


def raises(call, exc, names) -> str:
    """``call()`` raises exactly ``exc`` with every one of ``names`` in its message, which
    is returned."""
    with pytest.raises(Exception) as info:
        call()
    assert type(info.value) is exc, (type(info.value), str(info.value))
    for name in names:
        assert name in str(info.value), (name, str(info.value))
    return str(info.value)
