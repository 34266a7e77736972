"""numpydoc sections on every public callable, checked with numpydoc's own validator.

Every module of the package (every ``.py`` file under it, so a module that fails to import
fails its case instead of dropping out of the list) has its ``__all__`` walked; each
function and class named there goes through :func:`numpydoc.validate.validate` where it is
defined, with each public method or property of such a class. Only the checks in
:data:`ENFORCED` fail the test (numpydoc has many more, about style).
"""

import importlib
import inspect
from pathlib import Path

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

PACKAGE = Path(fastscc_ctrl.__file__).parent


def _module_name(path):
    """Dotted name of a source file of the package (a package's ``__init__`` is the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


#: Every module, from the files on disk: ``pkgutil.walk_packages`` would silently skip a
#: subpackage that raises ImportError, and with it all of its modules.
SOURCES = sorted(PACKAGE.rglob("*.py"))
MODULES = [_module_name(path) for path in SOURCES]
PACKAGES = {_module_name(path) for path in SOURCES if path.name == "__init__.py"}
#: Leaf modules that define no public callable: the ``python -m`` entry point (it only calls
#: ``cli.main``) and the version string. Every other leaf module must define at least one.
NO_CALLABLES = {"fastscc_ctrl.__main__", "fastscc_ctrl._version"}


def _home(obj):
    """Dotted name of a function or class where it is defined."""
    return f"{obj.__module__}.{obj.__qualname__}"


def _exported(module_name):
    """The functions and classes of the package named in the ``__all__`` of ``module_name``."""
    mod = importlib.import_module(module_name)
    objs = [getattr(mod, name) for name in getattr(mod, "__all__", ())]
    return [obj for obj in objs if (inspect.isfunction(obj) or inspect.isclass(obj))
            and obj.__module__.split(".")[0] == "fastscc_ctrl"]


def _listed_at_home(obj):
    """Whether ``obj`` is named in the ``__all__`` of the module that defines it."""
    home = importlib.import_module(obj.__module__)
    return obj.__name__ in getattr(home, "__all__", ())


def public_callables(module_name):
    """Dotted names of the public callables checked in the case of ``module_name``.

    Parameters
    ----------
    module_name : str
        A module of the package.

    Returns
    -------
    list of str
        The functions and classes named in its ``__all__`` and defined there, and those it
        re-exports from a module whose own ``__all__`` does not name them (each is checked
        once, in its defining module's case where that module lists it), each under the
        name of the module that defines it; then the public methods and properties of
        those classes.
    """
    names = []
    for obj in _exported(module_name):
        if obj.__module__ != module_name and _listed_at_home(obj):
            continue
        names.append(_home(obj))
        if inspect.isclass(obj):
            names += [f"{_home(obj)}.{attr}" for attr, value in vars(obj).items()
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
    names = public_callables(module_name)
    # A leaf module with nothing to check is a module whose ``__all__`` lost its callables
    # (or never had them): the case would pass without validating anything.
    if module_name not in PACKAGES | NO_CALLABLES:
        assert names, f"{module_name}: no public function or class in __all__ to validate"
    bad = {name: errs for name in names if (errs := enforced_errors(name))}
    assert not bad, "\n".join(f"{name}: {'; '.join(errs)}" for name, errs in bad.items())


def test_every_exported_callable_is_validated():
    # The cases above together validate every function and class that any ``__all__`` of
    # the package names (re-exports included, under their defining module), and at least
    # one per leaf module: a filter that dropped objects would leave some unchecked.
    checked = {name for module_name in MODULES for name in public_callables(module_name)}
    exported = {_home(obj) for module_name in MODULES for obj in _exported(module_name)}
    assert exported <= checked, sorted(exported - checked)
    leaves = [m for m in MODULES if m not in PACKAGES | NO_CALLABLES]
    homes = {name.rsplit(".", 1)[0] for name in exported}
    assert set(leaves) <= homes, sorted(set(leaves) - homes)
    assert len(exported) >= len(leaves) > 10


def test_the_module_list_is_the_files_on_disk():
    # The subpackages and their modules are all there (a walk that skipped a subpackage
    # would miss these), and nothing is listed twice.
    for name in ("fastscc_ctrl", "fastscc_ctrl.loop", "fastscc_ctrl.scc.optics",
                 "fastscc_ctrl.modal.simulate", "fastscc_ctrl.report.margins", "fastscc_ctrl.commands.gains"):
        assert name in MODULES
    assert len(MODULES) == len(set(MODULES))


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
