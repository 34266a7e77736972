"""The loop is one object: a Plant and a LoopModel carried through every layer.

Checked over the source with :mod:`ast` (every module below the command line: the core, the
optimisation layer, both simulators and the studies), and on the objects themselves: the
integrators' fast paths are chosen by the transfer function's structure, not by its class,
and the value objects compare with ``==`` to a bool.
"""

import ast
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import fastscc_ctrl
from fastscc_ctrl import FilterController, GainMap, Integrator, LeakyIntegrator, LoopModel, Plant
from fastscc_ctrl.margins import margins, max_stable_gain, max_stable_scale

PACKAGE = Path(fastscc_ctrl.__file__).parent
#: what a person runs and reads: these turn options into plants and may hold loose numbers
COMMAND_LAYER = {"commands", "report", "cli.py", "__main__.py"}
#: the loop objects' constructors, and records whose fields are the numbers a file or a
#: config holds (each builds its plant on demand: ``.plant``)
ALLOWED = {"Plant", "LoopModel", "DemoConfig", "Telemetry"}


def _public_signatures():
    """(module, qualified name, parameter names) of every public function, method and
    dataclass below the command layer."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.relative_to(PACKAGE).parts[0] in COMMAND_LAYER:
            continue
        tree = ast.parse(path.read_text())

        def visit(body, prefix, public):
            for node in body:
                if isinstance(node, ast.FunctionDef):
                    if public and (not node.name.startswith("_") or node.name == "__init__"):
                        a = node.args
                        yield path, prefix + node.name, [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
                elif isinstance(node, ast.ClassDef):
                    pub = public and not node.name.startswith("_")
                    fields = [n.target.id for n in node.body
                              if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)]
                    if pub and fields:
                        yield path, node.name + " (fields)", fields
                    yield from visit(node.body, node.name + ".", pub)

        yield from visit(tree.body, "", True)


def test_no_public_function_takes_a_frame_period_and_a_delay():
    found = list(_public_signatures())
    assert len(found) > 300  # the scan sees the package (a broken walk would pass vacuously)
    loose = [f"{p.relative_to(PACKAGE)}: {name}({', '.join(args)})" for p, name, args in found
             if {"ts", "delay"} <= set(args) and name.split(" ")[0].split(".")[0] not in ALLOWED]
    assert loose == []


def test_loop_model_constructors_agree():
    c = LeakyIntegrator(np.array([0.3, 1.2]), 0.99)
    ref = LoopModel(Plant(0.004, 0.0013, "hybrid"), c)
    assert LoopModel(0.004, 0.0013, c, "hybrid") == ref
    assert LoopModel(ts=0.004, delay=0.0013, controller=c, model="hybrid") == ref
    assert LoopModel(plant=Plant(0.004, 0.0013, "hybrid"), controller=c) == ref
    assert LoopModel(0.004, 0.0013, c) != ref  # the default model is the discrete one
    assert LoopModel(0.004, 0.0013, c).model == "discrete"
    with pytest.raises(ValueError, match="disagrees"):
        LoopModel(Plant(0.004, 0.001, "hybrid"), c, model="discrete")
    with pytest.raises(ValueError, match="ts must be in"):
        LoopModel(-1.0, 0.001, c)


def test_plant_delay_split_and_coefficients():
    # tau = (m + a) T: 2 T exactly is m = 2, a = 0 (not 1.999...), so P = z^-3
    p = Plant(0.004, 0.008)
    assert (p.m, p.a) == (2, 0.0)
    assert_allclose(p.coefficients(), [0, 0, 0, 1.0])
    q = Plant(0.004, 0.0061)  # 1.525 frames: P = z^-2 (0.475 + 0.525 z^-1)
    assert q.m == 1 and q.a == pytest.approx(0.525)
    assert_allclose(q.coefficients(), [0, 0, 0.475, 0.525])
    # the response is the coefficients' polynomial in z^-1, an independent evaluation
    f = np.linspace(0, 125, 17)
    zinv = np.exp(-2j * np.pi * f * 0.004)
    assert_allclose(q.response(f), np.polyval(q.coefficients()[::-1], zinv), atol=1e-15)
    # and python-control's transfer function of the plant has that frequency response
    tf = q.to_control()
    assert_allclose(tf(np.exp(2j * np.pi * f * 0.004)), q.response(f), atol=1e-14)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
@pytest.mark.parametrize("controller", [Integrator(np.array([0.4, 1.1, 2.0])),
                                        LeakyIntegrator(np.array([0.4, 1.1]), 0.97)])
def test_fast_path_is_chosen_by_structure(model, controller):
    loop = LoopModel(Plant(0.004, 0.001, model), controller)
    as_filter = loop.with_controller(controller.as_filter())
    assert isinstance(as_filter.controller, FilterController)
    a, b = margins(loop), margins(as_filter)
    for name in ("phase_margin_deg", "gain_margin", "modulus_margin", "max_stable_gain",
                 "noise_gain", "crossover_hz"):
        assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=0, err_msg=name)
    # the integrator's maximum stable gain is g x its maximum stable scale (two routes)
    g = np.asarray(controller.gain)
    assert_allclose(a.max_stable_gain,
                    max_stable_gain(loop.plant, np.broadcast_to(controller.leak, g.shape)))
    assert_allclose(g * max_stable_scale(as_filter), a.max_stable_gain, rtol=1e-9)


def test_scaled_numerator_and_denominator_are_still_an_integrator():
    # 2 g / (2 - 2 l z^-1) is g / (1 - l z^-1): structure, not the coefficients' scale
    c = FilterController([1.0], [2.0, -1.9])
    integ = c.integrator_form()
    assert isinstance(integ, LeakyIntegrator)
    assert (integ.gain, integ.leak) == (0.5, 0.95)
    # trailing zero coefficients are no terms; an extra pole is no integrator
    assert FilterController([0.5, 0.0], [1.0, -1.0, 0.0]).integrator_form() == Integrator(0.5)
    assert FilterController([0.5], np.convolve([1, -1], [1, -0.5])).integrator_form() is None
    assert FilterController([0.5, 0.1], [1.0, -1.0]).integrator_form() is None


def test_value_objects_compare_to_a_bool():
    a = FilterController(np.array([[0.5], [0.7]]), [1.0, -1.0])
    b = FilterController(np.array([[0.5], [0.7]]), [1.0, -1.0])
    assert (a == b) is True and (a != b) is False
    assert (a == FilterController(np.array([[0.5], [0.8]]), [1.0, -1.0])) is False
    assert (Integrator(np.array([0.2, 1.1])) == Integrator(np.array([0.2, 1.1]))) is True
    assert (Integrator(0.5) == a) is False
    l1 = LoopModel(0.004, 0.001, a)
    assert (l1 == LoopModel(0.004, 0.001, b)) is True
    assert (l1 == LoopModel(0.004, 0.002, b)) is False
    assert len({Plant(0.004, 0.001), Plant(0.004, 0.001), Plant(0.004, 0.001, "hybrid")}) == 2
    g = GainMap(np.array([0.1, np.nan]), meta={"ts": 0.004, "delay": 0.001})
    assert (g == GainMap(np.array([0.1, np.nan]), meta={"ts": 0.004, "delay": 0.001})) is True
    assert (g == GainMap(np.array([0.1, 0.2]), meta={"ts": 0.004, "delay": 0.001})) is False
    assert g.plant == Plant(0.004, 0.001)


def test_h_u_and_h_n_and_characteristic_polynomial_agree():
    # H_n = P H_u, H_rej + H_n = 1 from different terms; and the closed-loop poles (roots of
    # the characteristic polynomial) are python-control's poles of the feedback loop
    import control

    c = FilterController([0.6, -0.3], [1.0, -1.2, 0.2])
    loop = LoopModel(Plant(0.004, 0.0061), c)
    f = np.linspace(0.5, 125, 41)
    assert_allclose(loop.plant.response(f) * loop.h_u(f), loop.h_n(f), rtol=1e-12)
    assert_allclose(1.0 / (1.0 + loop.h_ol(f)), loop.h_rej(f), rtol=1e-12)
    ours = np.sort_complex(np.roots(loop.characteristic_polynomial()))
    cl = control.feedback(loop.to_control(), 1)
    theirs = np.sort_complex(control.poles(cl))
    theirs = theirs[np.abs(theirs) > 1e-9]  # python-control keeps cancelled poles at 0
    ours = ours[np.abs(ours) > 1e-9]
    assert_allclose(ours, theirs, atol=1e-9)
