"""``sims/check_reports.py``: what its comparison of a report with its rerun ignores, and what not."""

REPORT = """# Study

| loop | contrast | residual |
|---|---|---|
| g = 0.2 | 3.81e-05 | 2.200 |

Run time: 41.3 s wall on 2 CPUs (load average 0.4).
The fit took 3.2 s; 12 modes at the bound, T_s = 4 ms.

## Wall times

| step | s |
|---|---|
| optics | 127.5 |
"""


def test_numbers_must_agree_times_need_not(sims_script):
    mod = sims_script("check_reports")
    assert mod.differences(REPORT, REPORT) == []
    retimed = (REPORT.replace("41.3 s", "52.0 s").replace("0.4)", "1.9)").replace("3.2 s", "4.0 s")
               .replace("127.5", "131.0"))
    assert mod.differences(REPORT, retimed) == []
    for old, new in (("3.81e-05", "3.82e-05"), ("2.200", "2.201"), ("12 modes", "13 modes")):
        diffs = mod.differences(REPORT, REPORT.replace(old, new))
        assert len(diffs) == 1 and new in diffs[0], (old, diffs)
    more = REPORT.replace("| 2.200 |\n", "| 2.200 |\n| g = 1.1 | 4.0e-05 | 3.7 |\n")
    assert mod.differences(REPORT, more) != []  # a row more


def test_bad_report_name_is_one_line_exit_2(capsys, sims_script):
    mod = sims_script("check_reports")
    assert mod.main(["--only", "nonsense"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--only" in err and "demo" in err
