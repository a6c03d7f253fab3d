"""Execute the notebooks in notebooks/ with parameter overrides, optionally rendering HTML.

    python -m coaxjax.notebooks [--full] [--html] [--out DIR] [names...]

Each notebook has exactly one code cell tagged "parameters" (sizes, paths, a FULL flag).
The runner executes an in-memory copy with a cell injected right after it (tagged
"injected-parameters", as papermill does) that assigns the overrides: the small sizes of
`SMALL` by default, `FULL = True` with --full, and `OUT` (where the notebook writes its
result files and figures: DIR/<name>, default out/notebooks/<name>). The committed .ipynb
files are never written. With --html, an HTML rendering with the figures embedded is written
to DIR/<name>.html (default notebooks/<name>.html).

Exit status: 0 all notebooks ran, 1 a cell failed (the notebook and cell are named), 2 a bad
notebook name or option (one line on stderr).
"""

from __future__ import annotations

import argparse
import copy
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from coaxjax.resources import REPO_ROOT

NOTEBOOK_DIR = REPO_ROOT / "notebooks"
NOTEBOOKS = ("statistical_comparison", "paper_reproduction", "tuning")
DEFAULT_OUT = REPO_ROOT / "out" / "notebooks"
PARAMETERS_TAG = "parameters"
INJECTED_TAG = "injected-parameters"
KERNEL_NAME = "python3"
CELL_TIMEOUT_S = 3600  # per cell: a --full run tunes and sweeps for a long time

# Overrides of a small run (tests and the default): seconds to a minute per notebook on two
# cores, dominated by XLA compilation (one closed loop per controller).
SMALL: dict[str, dict[str, Any]] = {
    "statistical_comparison": {
        "FULL": False,
        "CONTROLLERS": ["pd", "smc", "adaptive_backstepping"],
        "REALISATIONS": 8,
        "DURATION": 2.0,
        "GAIN_SAMPLES": 1,
        "N_BOOT": 500,
    },
    "paper_reproduction": {"FULL": False, "REALISATIONS": 4, "DURATION": 2.0},
    "tuning": {
        "FULL": False,
        "CONTROLLERS": ["pd", "smc"],
        "ITERATIONS": 2,
        # 8: the evolution strategy's 2 x 4 gain sets on 1 gust each spend exactly the
        # gradient's budget (equal compute, tune.config)
        "REALISATIONS": 8,
        "HELDOUT_REALISATIONS": 8,  # = REALISATIONS: one compiled evaluation, not two
        "DURATION": 2.0,
        "EPS": [0.3],  # one boundary-layer stage: one compiled gradient step
        "EVAL_REALISATIONS": 8,
    },
}
FULL_OVERRIDES: dict[str, Any] = {"FULL": True}


class NotebookError(Exception):
    """A notebook is malformed or one of its cells failed; the message names which."""


def notebook_path(name: str) -> Path:
    """notebooks/<name>.ipynb for a name in NOTEBOOKS (ValueError otherwise)."""
    stem = Path(name).stem if name.endswith(".ipynb") else name
    if stem not in NOTEBOOKS:
        raise ValueError(f"unknown notebook {name!r} (allowed: {', '.join(NOTEBOOKS)})")
    if not NOTEBOOK_DIR.is_dir():
        # Not shipped in the wheel: the notebooks read and write the source checkout (REPO_ROOT/out,
        # the outputs of `make run`/`make paper`/`make tune`), so they run from a clone only.
        raise ValueError(
            f"no notebooks/ beside the package ({NOTEBOOK_DIR}): the notebooks are not installed "
            "with coaxjax; run them from a source checkout (git clone, then `make notebooks`)"
        )
    return NOTEBOOK_DIR / f"{stem}.ipynb"


def parameter_cell_index(nb: Any) -> int:
    """Index of the single code cell tagged "parameters" (NotebookError if not exactly one)."""
    idx = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"
           and PARAMETERS_TAG in c.get("metadata", {}).get("tags", [])]  # fmt: skip
    if len(idx) != 1:
        raise NotebookError(f"expected exactly one cell tagged {PARAMETERS_TAG!r}, found "
                            f"{len(idx)}")  # fmt: skip
    return idx[0]


def inject_parameters(nb: Any, parameters: Mapping[str, Any]) -> Any:
    """A copy of `nb` with a code cell assigning `parameters` (Python literals, via repr)
    inserted right after the parameters cell. Every name must already be assigned there."""
    import nbformat

    i = parameter_cell_index(nb)
    src = nb.cells[i].source
    assigned = {line.split("=")[0].strip() for line in src.splitlines() if "=" in line}
    missing = [k for k in parameters if k not in assigned]
    if missing:
        raise NotebookError(f"parameters cell has no {', '.join(missing)}")
    out = copy.deepcopy(nb)
    lines = ["# Parameters injected by coaxjax.notebooks"]
    lines += [f"{k} = {v!r}" for k, v in parameters.items()]
    cell = nbformat.v4.new_code_cell("\n".join(lines), metadata={"tags": [INJECTED_TAG]})
    out.cells.insert(i + 1, cell)
    return out


def venv_kernel_manager(kernel_name: str = KERNEL_NAME) -> Any:
    """A KernelManager whose "python3" kernel runs this interpreter (sys.executable), so the
    notebooks import the coaxjax of this environment whatever kernelspecs the user has."""
    from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
    from jupyter_client.manager import AsyncKernelManager

    class _SpecManager(KernelSpecManager):
        def get_kernel_spec(self, name: str) -> KernelSpec:
            if name == KERNEL_NAME:
                from ipykernel.kernelspec import get_kernel_dict

                return KernelSpec(resource_dir="", **get_kernel_dict())
            return super().get_kernel_spec(name)

    return AsyncKernelManager(kernel_name=kernel_name, kernel_spec_manager=_SpecManager())


def execute_notebook(
    name: str,
    *,
    full: bool = False,
    parameters: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    timeout: int = CELL_TIMEOUT_S,
) -> Any:
    """Execute notebooks/<name>.ipynb in memory and return the executed NotebookNode.

    Overrides: SMALL[name] (or FULL_OVERRIDES with full), then `parameters`, then OUT =
    out/<name> (default out/notebooks/<name>). The kernel runs in the repository root with
    this interpreter. Raises NotebookError naming the cell when a cell fails.
    """
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    path = notebook_path(name)
    stem = path.stem
    nb = nbformat.read(path, as_version=4)
    params = dict(FULL_OVERRIDES if full else SMALL[stem])
    params |= dict(parameters or {})
    params["OUT"] = str(Path(out or DEFAULT_OUT).resolve() / stem)
    run = inject_parameters(nb, params)
    client = NotebookClient(
        run,
        timeout=timeout,
        kernel_name=KERNEL_NAME,
        km=venv_kernel_manager(),
        resources={"metadata": {"path": str(REPO_ROOT)}},
    )
    try:
        client.execute(cleanup_kc=True)  # shut the kernel down: we own its manager
    except CellExecutionError as e:
        failed = next((i for i, c in enumerate(run.cells) if c.cell_type == "code"
                       and any(o.get("output_type") == "error" for o in c.get("outputs", []))),
                      None)  # fmt: skip
        lines = re.sub(r"\x1b\[[0-9;]*m", "", str(e)).strip().splitlines()  # no ANSI colours
        last = lines[-1] if lines else type(e).__name__
        raise NotebookError(f"{path.name}: cell {failed} failed: {last}") from e
    return run


def export_html(nb: Any, path: str | Path) -> Path:
    """Write an HTML rendering of an executed notebook (figures embedded) to `path`."""
    from nbconvert import HTMLExporter

    from coaxjax import results

    body, _ = HTMLExporter().from_notebook_node(nb)
    return results.write_text(path, body)


def run_notebooks(
    names: Sequence[str] | None = None,
    *,
    full: bool = False,
    html: bool = False,
    out: str | Path | None = None,
    parameters: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Execute the named notebooks (all by default); with html, write <name>.html into `out`
    (default notebooks/). Returns one {name, seconds, html} record per notebook."""
    paths = [notebook_path(n) for n in (names or NOTEBOOKS)]  # validate all names first
    records = []
    for p in paths:
        t0 = time.perf_counter()
        nb = execute_notebook(p.stem, full=full, out=out,
                              parameters=(parameters or {}).get(p.stem))  # fmt: skip
        rec: dict[str, Any] = {"name": p.stem, "seconds": time.perf_counter() - t0, "html": None}
        if html:
            target = Path(out) if out else NOTEBOOK_DIR
            rec["html"] = str(export_html(nb, target / f"{p.stem}.html"))
        records.append(rec)
    return records


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m coaxjax.notebooks",
                                     description="Execute the coaxjax notebooks.")  # fmt: skip
    parser.add_argument("names", nargs="*", help=f"notebooks to run (default: all of "
                        f"{', '.join(NOTEBOOKS)})")  # fmt: skip
    parser.add_argument("--full", action="store_true", help="full-size studies (slow)")
    parser.add_argument("--html", action="store_true", help="write HTML renderings")
    parser.add_argument("--out", default=None, help="directory for results and HTML")
    args = parser.parse_args(argv)
    for n in args.names or NOTEBOOKS:
        try:
            notebook_path(n)
        except ValueError as e:
            print(f"python -m coaxjax.notebooks: {e}", file=sys.stderr)
            return 2
    try:
        records = run_notebooks(args.names or None, full=args.full, html=args.html,
                                out=args.out)  # fmt: skip
    except NotebookError as e:
        print(f"python -m coaxjax.notebooks: {e}", file=sys.stderr)
        return 1
    for r in records:
        extra = f", {r['html']}" if r["html"] else ""
        print(f"{r['name']}: ran in {r['seconds']:.0f} s{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
