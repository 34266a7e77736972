"""numpydoc sections on every public callable, checked with numpydoc's own validator.

Every module's ``__all__`` is walked; each function and class defined there, and each public
method or property of such a class, goes through :func:`numpydoc.validate.validate`. Only the
checks in :data:`ENFORCED` fail the test (numpydoc has many more, about style).
"""

import importlib
import inspect
import pkgutil

import pytest
from numpydoc.validate import validate

import fastscc_ctrl

#: numpydoc check codes enforced (numpydoc.validate.ERROR_MSGS).
ENFORCED = {
    "GL08": "no docstring",
    "PR01": "a parameter of the signature is not documented",
    "PR02": "a documented parameter is not in the signature",
    "PR03": "parameters documented in another order than the signature's",
    "RT01": "no Returns section",
    "YD01": "no Yields section (generators)",
}

MODULES = sorted(m.name for m in pkgutil.walk_packages(fastscc_ctrl.__path__, "fastscc_ctrl."))


def public_callables(module_name):
    """Dotted names of the public callables defined in ``module_name``.

    Parameters
    ----------
    module_name : str
        A module of the package.

    Returns
    -------
    list of str
        Functions and classes named in its ``__all__`` and defined there (re-exports are
        checked where they are defined), then the public methods and properties of those
        classes.
    """
    mod = importlib.import_module(module_name)
    names = []
    for name in getattr(mod, "__all__", ()):
        obj = getattr(mod, name)
        if not (inspect.isfunction(obj) or inspect.isclass(obj)) or obj.__module__ != module_name:
            continue
        names.append(f"{module_name}.{name}")
        if inspect.isclass(obj):
            names += [f"{module_name}.{name}.{attr}" for attr, value in vars(obj).items()
                      if not attr.startswith("_")
                      and (inspect.isfunction(value) or isinstance(value, (classmethod, staticmethod, property)))]
    return names


def enforced_errors(dotted):
    """The :data:`ENFORCED` numpydoc errors of one object.

    Parameters
    ----------
    dotted : str
        Import path of the object.

    Returns
    -------
    list of str
        ``"CODE message"`` for each enforced error.
    """
    return [f"{code} {msg}" for code, msg in validate(dotted)["errors"] if code in ENFORCED]


@pytest.mark.parametrize("module_name", MODULES)
def test_public_callables_have_numpydoc_sections(module_name):
    bad = {name: errs for name in public_callables(module_name) if (errs := enforced_errors(name))}
    assert not bad, "\n".join(f"{name}: {'; '.join(errs)}" for name, errs in bad.items())


def _documented(x, y):
    """Add.

    Parameters
    ----------
    x, y : float
        Terms.

    Returns
    -------
    float
        Their sum.
    """
    return x + y


def _undocumented(x, y):
    """Add.

    Parameters
    ----------
    x : float
        A term.
    z : float
        Not a parameter.
    """
    return x + y


def test_the_validator_sees_missing_sections():
    # the check itself can fail: PR01 (y missing), PR02 (z unknown), RT01 (no Returns)
    assert enforced_errors(f"{__name__}._documented") == []
    codes = {e.split()[0] for e in enforced_errors(f"{__name__}._undocumented")}
    assert codes == {"PR01", "PR02", "RT01"}
