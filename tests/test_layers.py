"""The layer plan of docs/architecture.rst, checked statically over the package's import graph.

Every ``import`` statement of every module is read with :mod:`ast` (also those inside
functions, which a run-time check would miss): a module may import only modules of its own
layer or below; matplotlib lives in ``report`` only; cvxpy nowhere in the core.
"""

import ast
from pathlib import Path

import pytest

import fastscc_ctrl

PACKAGE = Path(fastscc_ctrl.__file__).parent

#: Layer of each top-level module or subpackage of ``fastscc_ctrl`` (docs/architecture.rst,
#: "Layers", bottom = 0). A new module must be placed here.
LAYERS = {
    "_version": 0, "_atomic": 0, "_progress": 0, "controllers": 0, "loop": 0,  # transfer functions
    "crossings": 0, "stability": 0, "margins": 0,  # crossings, stability, margins
    "psd": 1, "pol": 1, "spectra": 1, "telemetry": 1, "gainmap": 1, "dropouts": 1,  # data in and out
    "controller_file": 1,  # per-mode controller files (gain maps, synthesised controllers)
    "gains": 2, "optimize": 2, "rejection": 2, "science": 2, "quadratic_cost": 2, "limits": 2, "identify": 2,  # per-mode optimisation
    "synthesis": 2, "adaptive": 2, "lqg": 2, "design": 2,
    "_compiled": 2,  # the compiled likelihood recursion of identify
    "_threads": 0,  # the thread count of the package's FFTs and compiled kernels
    "_psd_kernels": 1, "_cost_kernels": 2,  # compiled kernels of psd and gains
    "sensor_noise": 1,  # the noise law of a sensor (used by the optimisers)
    "__init__": 2,  # the package's public API: what ``import fastscc_ctrl`` loads
    "modal": 3,  # the modal loop simulator
    "scc": 4,  # the SCC simulator
    "demo": 5, "sweep": 5, "studies": 5,  # studies
    "report": 6, "commands": 6, "cli": 6, "__main__": 6,  # what a person runs and reads
}
CORE_TOP = 2  #: layers 0..2 are the core: no matplotlib, no simulators
CVXPY_ALLOWED = {"synthesis", "adaptive"}  #: the only core modules that may import cvxpy
MATPLOTLIB_ALLOWED = {"report"}


def _key(module):
    """``fastscc_ctrl.a.b`` -> ``a`` (``__init__`` for the package itself)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path):
    """(dotted name, whether it is a package's ``__init__``) of a source file."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_package else parts), is_package


def imports_of(module, is_package, source):
    """Absolute names of the modules that ``source`` (module ``module``) imports."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module
            else:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[:len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([node.module] if node.module else []))
            folder = PACKAGE.parent / base.replace(".", "/")
            subs = [alias.name for alias in node.names  # "from . import x" may name a submodule
                    if base.startswith("fastscc_ctrl")
                    and ((folder / alias.name).is_dir() or (folder / f"{alias.name}.py").exists())]
            out += [f"{base}.{name}" for name in subs]
            if len(subs) < len(node.names):
                out.append(base)
    return out


def layer_violations(module, is_package, source):
    """Messages for every import of ``source`` that breaks the layer plan."""
    key = _key(module)
    if key not in LAYERS:
        return [f"{module} is not in the layer plan (tests/test_layers.py LAYERS, docs/architecture.rst)"]
    rank = LAYERS[key]
    bad = []
    for name in imports_of(module, is_package, source):
        top = name.split(".")[0]
        if top == "matplotlib" and key not in MATPLOTLIB_ALLOWED:
            bad.append(f"{module} imports {name}: plots live in fastscc_ctrl.report")
        elif top == "cvxpy" and rank <= CORE_TOP and key not in CVXPY_ALLOWED:
            bad.append(f"{module} imports {name}: the core does not import cvxpy")
        elif top == "fastscc_ctrl":
            target = _key(name)
            if target not in LAYERS:
                bad.append(f"{module} imports {name}, which is not in the layer plan")
            elif LAYERS[target] > rank:
                bad.append(f"{module} (layer {rank}) imports {name} (layer {LAYERS[target]})")
    return bad


SOURCES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(PACKAGE)) for p in SOURCES])
def test_module_keeps_to_its_layer(path):
    module, is_package = _module_name(path)
    assert layer_violations(module, is_package, path.read_text()) == []


def test_core_modules_exist_in_the_plan():
    # the core named by docs/architecture.rst is where the plan says
    for name in ("loop", "controllers", "margins", "psd", "pol", "telemetry", "gainmap", "gains"):
        assert LAYERS[name] <= CORE_TOP and (PACKAGE / f"{name}.py").exists()
    assert LAYERS["modal"] > CORE_TOP and LAYERS["scc"] > LAYERS["modal"]


@pytest.mark.parametrize("module, is_package, source, expect", [
    ("fastscc_ctrl.loop", False, "import matplotlib.pyplot as plt", "plots live"),
    ("fastscc_ctrl.margins", False, "def f():\n    from matplotlib.figure import Figure", "plots live"),
    ("fastscc_ctrl.gains", False, "import cvxpy as cp", "cvxpy"),
    ("fastscc_ctrl.pol", False, "from .modal import ModalLoop", "layer 3"),
    ("fastscc_ctrl.psd", False, "from . import scc", "layer 4"),
    ("fastscc_ctrl.loop", False, "from . import GainMap", "layer 2"),
    ("fastscc_ctrl.modal.simulate", False, "from ..scc.optics import OpticalTrain", "layer 4"),
    ("fastscc_ctrl.modal", True, "from ..report import margins", "layer 6"),
    ("fastscc_ctrl.telemetry", False, "import fastscc_ctrl.commands._common", "layer 6"),
    ("fastscc_ctrl.newthing", False, "", "not in the layer plan"),
])
def test_the_checker_catches_violations(module, is_package, source, expect):
    found = layer_violations(module, is_package, source)
    assert found and all(expect in message for message in found), found


def test_the_checker_allows_what_the_plan_allows():
    assert layer_violations("fastscc_ctrl.synthesis", False, "import cvxpy") == []
    assert layer_violations("fastscc_ctrl.report.margins", False,
                            "from matplotlib.figure import Figure\nfrom ..margins import margins") == []
    assert layer_violations("fastscc_ctrl.studies.closed_loop", False, "from .. import GainMap") == []
    assert layer_violations("fastscc_ctrl.optimize", False, "from .gains import minimize_cost") == []
