"""``mrobot experiment run``: a local batch with a progress bar (service.experiment_cli)."""

from __future__ import annotations

import csv
import io
import json

import pytest

from service.experiment_cli import main, run_batch
from tests.test_jobs_helpers import PARAMS, job_body, without_wall

pytestmark = pytest.mark.timeout(120)


def test_run_prints_summary_and_writes_results(tmp_path, capsys):
    """A quiet run prints the summary JSON only; --out writes the results JSON and CSV."""
    out = tmp_path / "runs.json"
    argv = ["experiment", "run", "-n", "5", "--seed", "4", "--params", json.dumps(PARAMS)]
    assert main([*argv, "--quiet", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    summary = json.loads(captured.out)
    assert summary["runs"] == 5 and "classes" in summary
    doc = json.loads(out.read_text())
    assert [r["index"] for r in doc["runs"]] == list(range(5))
    assert doc["provenance"]["seed"] == 4 and doc["complete"]
    assert main([*argv, "-q", "--out", str(tmp_path / "runs.csv")]) == 0
    rows = list(csv.DictReader(io.StringIO((tmp_path / "runs.csv").read_text())))
    assert [r["classification"] for r in rows] == [r["classification"] for r in doc["runs"]]


def test_progress_bar_on_stderr(capsys):
    """Without --quiet a tqdm bar counts the runs on stderr; stdout stays JSON."""
    argv = ["experiment", "run", "-n", "4", "--params", json.dumps(PARAMS), "--batch-size", "2"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "4/4" in captured.err and "run" in captured.err
    json.loads(captured.out)


def test_spec_file_and_batch_size_do_not_change_results(tmp_path):
    """A POST /v1/jobs body as --spec gives the same runs, whatever the batch size."""
    body = job_body(4, seed=9)
    a = run_batch(body, quiet=True, batch_size=1)
    b = run_batch(body, quiet=True, batch_size=4)
    assert without_wall(a["runs"]) == without_wall(b["runs"])
    spec = tmp_path / "job.json"
    spec.write_text(json.dumps(body))
    out = tmp_path / "r.json"
    assert main(["experiment", "run", "--spec", str(spec), "-q", "--out", str(out)]) == 0
    assert without_wall(json.loads(out.read_text())["runs"]) == without_wall(a["runs"])


@pytest.mark.parametrize(
    ("argv", "status"),
    [
        (["--robot", "r2d2", "-n", "2"], 404),
        (["-n", "0"], 422),
        (["-n", "2", "--params", '{"dt": -1}'], 422),
        (["-n", "2", "--scenario", "{nope"], 422),
        ([], 422),
    ],
)
def test_bad_input_is_exit_2(capsys, argv, status):
    """Bad input is exit status 2 with the error JSON (status, detail) on stderr."""
    assert main(["experiment", "run", "-q", *argv]) == 2
    err = json.loads(capsys.readouterr().err)
    assert err["status"] == status and err["detail"]
