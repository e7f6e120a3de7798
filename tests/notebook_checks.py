"""Shared checks of the jupytext-paired notebooks in notebooks/: execute one, read its outputs, check
that the committed .ipynb has the cells of the reviewed .py and the outputs of a full run."""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def execute(notebook: pathlib.Path, figures: pathlib.Path, smoke: bool, timeout: int):
    """Run the notebook (its .py source) top to bottom with JAXVES_NOTEBOOK_SMOKE and JAXVES_FIGURES set."""
    jupytext = pytest.importorskip("jupytext")
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = jupytext.read(notebook)
    env_backup = dict(os.environ)
    os.environ["JAXVES_NOTEBOOK_SMOKE"] = "1" if smoke else "0"
    os.environ["JAXVES_FIGURES"] = str(figures)
    try:
        client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=False,
                                         resources={"metadata": {"path": str(notebook.parent)}})
        client.execute()
    finally:
        os.environ.clear()
        os.environ.update(env_backup)
    nbformat.validate(nb)
    return nb


def outputs(nb, kinds):
    """(cell source, output) of every code-cell output whose output_type is in ``kinds``."""
    return [(c.source, o) for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.get("output_type") in kinds]


def printed(nb):
    return "\n".join(o.get("text", "") for _, o in outputs(nb, ("stream",)))


def displayed(nb):
    """(sources of the cells that display a PNG, number of inline to_jshtml animations)."""
    shown = outputs(nb, ("display_data", "execute_result"))
    pngs = [src for src, o in shown if "image/png" in o.get("data", {})]
    animations = sum('<div class="animation">' in o.get("data", {}).get("text/html", "") for _, o in shown)
    return pngs, animations


def assert_full_run(nb, checks: int, animations: int):
    """The outputs of a full run: every check passed (at least ``checks``), every saved figure displayed,
    ``animations`` inline animations."""
    text = printed(nb)
    assert "CHECK FAILED" not in text
    assert text.count("CHECK passed") >= checks
    pngs, shown = displayed(nb)
    saving = [c.source for c in nb.cells if c.cell_type == "code" and "savefig(" in c.source]
    assert saving and all(src in pngs for src in saving), "a cell saves a figure that it does not display"
    assert shown == animations


def assert_pair_in_sync(notebook: pathlib.Path, checks: int, animations: int):
    """The committed .ipynb has the cells of the .py (`jupytext --sync NOTEBOOK.py` after editing either)
    and the outputs of a full run, so that it renders with its figures on GitHub."""
    jupytext = pytest.importorskip("jupytext")
    paired_path = notebook.with_suffix(".ipynb")
    paired = jupytext.read(paired_path)
    assert paired.metadata["jupytext"]["formats"] == "ipynb,py:percent"
    cells = [(c.cell_type, c.source) for c in paired.cells]
    assert cells == [(c.cell_type, c.source) for c in jupytext.read(notebook).cells], \
        f"{notebook.name} and its .ipynb differ: run jupytext --sync {notebook.relative_to(ROOT)}"
    assert_full_run(paired, checks, animations)
    assert paired_path.stat().st_size < 3_000_000
