import csv
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.catalog import EXPERIMENTS, compare_report, delay_report, mean_sd
from experiments.experiment_command import run_experiments
from experiments.runner import COLUMNS

REPO = Path(__file__).resolve().parents[2]


SMOKE_S = 2.0  # simulated seconds a run: enough for every output, not for the figures


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """Every experiment's reduced grid, each run cut at SMOKE_S: the files they write."""
    out = tmp_path_factory.mktemp("results")
    run_experiments(
        list(EXPERIMENTS.values()), out, seeds=1, workers=2, reduced=True, max_time_s=SMOKE_S
    )
    return out


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The experiments whose reduced grid must arrive, run to the end."""
    out = tmp_path_factory.mktemp("whole")
    chosen = [EXPERIMENTS[n] for n in ("workspaces", "delay", "turnaround")]
    run_experiments(chosen, out, seeds=1, workers=2, reduced=True)
    return out


def read(out, name):
    with (out / name / "runs.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_each_experiment_writes_csv_plots_and_summary(reduced, name):
    rows = read(reduced, name)
    assert rows and set(COLUMNS) <= set(rows[0])
    for r in rows:
        assert float(r["time_s"]) > 0 and float(r["err_max_cm"]) >= float(r["err_mean_cm"]) >= 0
        assert float(r["wall_s"]) > 0 and int(r["cycles"]) >= 0
        assert float(r["time_s"]) <= SMOKE_S + 0.5
    summary = (reduced / name / "summary.md").read_text()
    assert "Paper" in summary and "Ours" in summary and "|---" in summary
    assert f"--max-time {SMOKE_S:g}" in summary and "not the experiment's figures" in summary
    if name != "unreachable":
        assert list((reduced / name).glob("*.png"))


def test_smoke_runs_keep_their_meaning(reduced):
    for r in read(reduced, "unreachable"):
        assert r["final_state"] == "unreachable" and float(r["path_length_m"]) < 0.01
    cost = read(reduced, "cost")
    fm = [float(r["work_per_cycle"]) for r in cost if r["planner"] == "fm"]
    hpf = [float(r["work_per_cycle"]) for r in cost if r["planner"] == "hpf"]
    assert min(fm) > 10 * max(hpf)  # N checks against delta-L additions
    assert (reduced / "summary.md").exists() is False  # only 'all' from the CLI writes it


@pytest.mark.slow
def test_reduced_results_are_sane(whole):
    for r in read(whole, "workspaces") + read(whole, "delay") + read(whole, "turnaround"):
        assert r["arrived"] == "True" and r["collided"] == "False"


def row(planner, delay, **values):
    base = {
        "planner": planner,
        "delay_s": delay,
        "err_max_cm": 1.0,
        "err_mean_cm": 0.5,
        "err_median_cm": 0.4,
        "time_s": 20.0,
        "min_clearance_cm": 5.0,
        "arrived": True,
        "collided": False,
    }
    base.update(values)
    return base


def test_summary_counts_wins(tmp_path):
    rows = [
        row("hpf", 0.1, err_max_cm=1.0, time_s=10.0, min_clearance_cm=9.0),
        row("fm", 0.1, err_max_cm=2.0, time_s=12.0, min_clearance_cm=2.0),
        row("hpf", 1.2, err_max_cm=5.0, err_mean_cm=3.0),
        row("fm", 1.2, err_max_cm=4.0, err_mean_cm=2.0),
    ]
    text = compare_report(rows, tmp_path)
    assert "better on max error at 1/2 delays" in text
    assert "keeps more clearance at 1/2" in text
    assert (tmp_path / "max_error.png").exists()


def test_delay_summary_quotes_the_paper_points(tmp_path):
    rows = [row("hpf", d, err_max_cm=m) for d, m in ((0.3, 3.0), (0.3, 4.0), (1.2, 9.0))]
    text = delay_report(rows, tmp_path)
    assert "Ours at 0.3 s" in text and "max 4.00 cm" in text and "max 9.00 cm" in text
    assert "3.50 ± 0.71" in text


def test_mean_sd():
    assert mean_sd([1.0, 3.0]) == (2.0, pytest.approx(1.4142, rel=1e-3))
    assert mean_sd([2.0]) == (2.0, 0.0)


def test_the_catalog_loads_matplotlib_only_to_plot():
    # In a fresh interpreter: this test process may have plotted already.
    probe = (
        "import sys, experiments.catalog, experiments.plots, experiments.experiment_command;"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "1e9", "soon"])
def test_a_bad_max_time_is_refused_in_one_line(bad, capsys):
    import ispace_cli

    with pytest.raises(SystemExit) as info:
        ispace_cli.main(["experiment", "unreachable", "--reduced", "--max-time", bad])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--max-time" in err and "Traceback" not in err
