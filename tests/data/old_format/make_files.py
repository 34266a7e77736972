"""Write the old-format controller files of this folder (read by tests/test_controller_files.py).

They were written by the writers of commit 3bc7caa, before the per-mode controller files had
their common core keys (MODEL, CONTROL, MSHAPE and DATE in every file), by running this
script with that commit's package first on the path::

    git archive 3bc7caa fastscc_ctrl | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old python tests/data/old_format/make_files.py

Files: ``gain_map_leaky.fits`` and ``.json`` (a leaky-integrator map of 2 x 3 modes with a
per-mode optical gain), ``gain_map_bare.fits`` (a map of bare gains: no loop parameters), and
``controllers.fits`` and ``.json`` (synthesised controllers of 2 x 2 modes, order 3).
"""

from pathlib import Path


def main(folder):
    """Write the files into ``folder``.

    Parameters
    ----------
    folder : Path
        Where to write.
    """
    import numpy as np

    from fastscc_ctrl.gainmap import GainMap
    from fastscc_ctrl.loop import Plant
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
    from fastscc_ctrl.optimize import optimize_gains
    from fastscc_ctrl.science import spectra_from_telemetry
    from fastscc_ctrl.synthesis import SynthesisSpec, synthesize

    plant = Plant(0.004, 0.0013)
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.1, 6), np.linspace(3.0, 20.0, 6))
    run = ModalLoop(plant, n_sub=4).simulate(turb, 0.1, 2048, open_loop=True,
                                             rng=np.random.default_rng(7))
    y = run.measurements.reshape(2048, 2, 3)
    og = np.array([[1.0, 0.8, 1.2], [0.9, 1.1, 1.0]])
    gm = optimize_gains(y, plant, controller="leaky", optical_gain=og)
    gm.write(folder / "gain_map_leaky.fits", force=True)
    gm.write(folder / "gain_map_leaky.json", force=True)
    GainMap(np.array([0.5, 0.0, 1.2]), flags=np.array([0, 1, 0], np.uint8)).write(
        folder / "gain_map_bare.fits", force=True)
    spectra = spectra_from_telemetry(run.measurements[:, :4], plant)
    res = synthesize(spectra, SynthesisSpec(order=3))
    res.write(folder / "controllers.fits", force=True, mode_shape=(2, 2))
    res.write(folder / "controllers.json", force=True, mode_shape=(2, 2))


if __name__ == "__main__":
    main(Path(__file__).resolve().parent)
