"""The notebooks: committed without outputs, one parameters cell each, and every cell runs at
small size (coaxjax.notebooks.SMALL) in a kernel of this environment's interpreter.

Executing the three notebooks takes a few minutes on two cores (XLA compilation of one closed
loop per controller dominates); each notebook is executed once and shared by this module's
tests.
"""

import hashlib
import sys
from pathlib import Path

import nbformat
import pytest

from coaxjax import notebooks

pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NAMES = list(notebooks.NOTEBOOKS)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("name", NAMES)
def test_committed_notebook_has_no_outputs(name):
    nb = nbformat.read(notebooks.notebook_path(name), as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        assert cell.outputs == [], f"{name}: cell {i} has committed outputs"
        assert cell.execution_count is None, f"{name}: cell {i} has an execution count"
    assert "widgets" not in nb.metadata
    assert nb.metadata["kernelspec"]["name"] == notebooks.KERNEL_NAME


@pytest.mark.parametrize("name", NAMES)
def test_notebook_has_one_parameters_cell_with_every_small_override(name):
    nb = nbformat.read(notebooks.notebook_path(name), as_version=4)
    i = notebooks.parameter_cell_index(nb)
    run = notebooks.inject_parameters(nb, {**notebooks.SMALL[name], "OUT": "x"})
    injected = run.cells[i + 1]
    assert injected.metadata["tags"] == [notebooks.INJECTED_TAG]
    assert "OUT = 'x'" in injected.source and "FULL = False" in injected.source
    assert len(run.cells) == len(nb.cells) + 1
    assert nb.cells[i + 1].source == run.cells[i + 2].source  # the original is not touched


def test_inject_parameters_rejects_unknown_names_and_missing_cell():
    nb = nbformat.v4.new_notebook(
        cells=[nbformat.v4.new_code_cell("A = 1", metadata={"tags": ["parameters"]})]
    )
    with pytest.raises(notebooks.NotebookError, match="no B"):
        notebooks.inject_parameters(nb, {"B": 2})
    with pytest.raises(notebooks.NotebookError, match="exactly one"):
        notebooks.parameter_cell_index(nbformat.v4.new_notebook())


def test_cli_bad_name_exits_2_with_one_line(capsys):
    assert notebooks.main(["no_such_notebook"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_notebook" in err[0] and "statistical_comparison" in err[0]


@pytest.mark.slow
def test_kernel_runs_this_interpreter(tmp_path):
    from nbclient import NotebookClient

    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("import sys; sys.executable")])
    client = NotebookClient(nb, km=notebooks.venv_kernel_manager(),
                            kernel_name=notebooks.KERNEL_NAME, timeout=120,
                            resources={"metadata": {"path": str(tmp_path)}})  # fmt: skip
    client.execute(cleanup_kc=True)
    out = nb.cells[0].outputs[0]["data"]["text/plain"]
    assert Path(out.strip("'\"")).resolve() == Path(sys.executable).resolve()


@pytest.fixture(scope="module")
def executed(once_per_run, request):
    """name -> (executed NotebookNode, its OUT directory); each notebook run once per test
    run, small, whichever worker asks first (conftest's once_per_run; the executed notebook is
    read back from DIR/executed.ipynb). The paper notebook runs after conftest's paper_small,
    `coaxjax paper` at the same size: its kernel loads those programs from the persistent
    compilation cache."""

    def run(name):
        if name == "paper_reproduction":
            request.getfixturevalue("paper_small")

        def make(root):
            before = _digest(notebooks.notebook_path(name))
            nb = notebooks.execute_notebook(name, out=root)  # NotebookError names the cell
            assert _digest(notebooks.notebook_path(name)) == before, "committed file changed"
            nbformat.write(nb, root / "executed.ipynb")

        root = once_per_run(f"notebook_{name}", make)
        return nbformat.read(root / "executed.ipynb", as_version=4), root / name

    return run


# Files each notebook must produce (its tables and paper-ready figures).
EXPECTED = {
    "statistical_comparison": ["pairwise.csv", "friedman.csv", "failure_rates.csv",
                               "envelope.csv", "conclusions.md",
                               "figures/cd_diagram_l2_error_roll.pdf",
                               "figures/ranking_stability_l2_error_roll.png"],
    "paper_reproduction": ["table1_beside_paper.csv", "table2_beside_paper.csv",
                           "findings.csv", "conclusions.md", "figures/tables_beside_paper.pdf",
                           "paper/fig02_roll.png"],
    "tuning": ["tuned_gains.toml", "hand_vs_tuned.csv", "conclusions.md",
               "figures/learning_curves.png", "figures/tuned_over_hand.pdf"],
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes_at_small_size(executed, name):
    nb, out = executed(name)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]  # fmt: skip
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if "image/png" in o.get("data", {})]  # fmt: skip
    assert images, "no inline figure was displayed"
    missing = [f for f in EXPECTED[name] if not (out / f).is_file()]
    assert not missing, f"{name} did not write {missing}"


def test_paper_conclusions_come_from_the_summary(executed):
    import csv
    import json

    _, out = executed("paper_reproduction")
    summary = json.loads((out / "paper" / "summary.json").read_text())
    with open(out / "findings.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["conclusion (paper)"] for r in rows] == [
        f["finding"] for f in summary["findings_monte_carlo"]
    ]
    assert [r["survives (Monte Carlo)"] == "True" for r in rows] == [
        f["holds"] for f in summary["findings_monte_carlo"]
    ]


def test_html_export_embeds_figures(executed, tmp_path):
    nb, _ = executed("statistical_comparison")
    path = notebooks.export_html(nb, tmp_path / "statistical_comparison.html")
    html = path.read_text()
    assert "data:image/png;base64" in html and "Friedman" in html
