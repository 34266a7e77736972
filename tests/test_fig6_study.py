"""``sims/fig6_study.py --quick``: a smoke run of the figure-6 pipeline (sweeps -> table -> report).

Checked: the table has a row per atmosphere, magnitude, seed and loop; the hindsight constant is
the lowest constant gain of each seed in each metric; ``--summary-only`` redraws the same
README from the table; bad input exits 2 with one line.
"""

import numpy as np
import pytest

pytest.importorskip("pandas")
pytest.importorskip("pyarrow")


@pytest.mark.slow
def test_quick_pipeline(tmp_path, capsys, sims_script):
    import pandas as pd

    mod = sims_script("fig6_study")
    work, out = tmp_path / "work", tmp_path / "report"
    argv = ["--quick", "--workers", "0", "--magnitudes", "3", "--work", str(work), "--out", str(out)]
    assert mod.main(argv) == 0
    for name in mod.FILES:
        assert (out / name).is_file(), name
    table = pd.read_parquet(out / mod.TABLE)
    assert len(table) == 2 * 1 * 1 * len(mod.LOOPS)
    assert set(table["atmosphere"]) == {"frozen", "xao"} and set(table["loop"]) == set(mod.LOOPS)
    t = mod.with_hindsight(table)
    for atm in ("frozen", "xao"):
        g = t[t["atmosphere"] == atm].set_index("loop")
        for metric in mod.METRICS:
            assert g.loc["hindsight", metric] == min(g.loc[c, metric] for c in mod.CONSTANTS)
    r = mod.ratios(t)
    assert np.all(r[r["loop"].isin(mod.CONSTANTS)]["ratio"] >= 1 - 1e-12)
    readme = (out / "README.md").read_text()
    assert mod.main(["--summary-only", "--work", str(work), "--out", str(out)]) == 0
    assert (out / "README.md").read_text() == readme
    # without --force an existing report is refused before any run
    capsys.readouterr()
    assert mod.main(argv) == 2
    assert "--force" in capsys.readouterr().err


def test_bad_input_exits_2(tmp_path, capsys, sims_script):
    mod = sims_script("fig6_study")
    assert mod.main(["--workers", "-1", "--out", str(tmp_path / "r")]) == 2
    assert mod.main(["--magnitudes", "bright", "--out", str(tmp_path / "r")]) == 2
    assert mod.main(["--summary-only", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "--workers" in err[0] and "--magnitudes" in err[1] and "fig6.parquet" in err[2]
    assert not (tmp_path / "r").exists()
