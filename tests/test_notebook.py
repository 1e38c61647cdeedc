"""The example notebook runs headless, and results, metrics and a study's result display themselves as tables."""

import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parents[1]


def test_the_example_notebook_runs_headless_and_displays_tables():
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(ROOT / "examples" / "notebook.ipynb", as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    html = [o["data"]["text/html"] for o in outputs if "text/html" in o.get("data", {})]
    assert any("<table" in h and "<td>iae</td>" in h and "<th>j5</th>" in h for h in html)  # the metrics, per joint
    assert any("super_twisting" in h and "samples" in h for h in html)  # the result's summary
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the figure
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "the largest on joint" in printed


def test_a_result_and_its_metrics_render_as_html_tables():
    import sensorless_ctrl as sc
    from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR

    scenario = sc.load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml").with_overrides(
        {"duration_s": 0.1}
    )
    result = scenario.run()
    metrics = scenario.metrics_of(result, warn=False)
    page = metrics._repr_html_()
    assert page.count("<tr>") == 1 + 8  # the header and one row per metric shown
    for value in metrics.iae:
        assert f"{value:.4g}" in page  # every joint's IAE, as the command line prints it
    assert isinstance(metrics.iae, np.ndarray) and metrics.iae.sum() > 0
    summary = result._repr_html_()
    assert "<table" in summary and f"{len(result.t_s)} samples" in summary and "python" in summary


def test_a_study_result_renders_its_verdicts_with_the_claims_in_words():
    from sensorless_ctrl.study.core import StudyResult

    verdicts = json.loads((ROOT / "docs" / "study" / "verdicts.json").read_text())
    identified = verdicts["identified"]["verdicts"]
    study = StudyResult(ROOT / "docs" / "study", {}, [], identified, [], {}, 12.5)
    page = study._repr_html_()
    for v in identified:
        assert v["statement"] in page and v["claim"] not in page.replace(v["statement"], "")
    assert page.count("<tr>") == 1 + len(identified)
