"""The study site: static HTML of the whole study, built with Sphinx and myst-nb.

``python -m studyutils site`` (``make site``) writes ``build/site/`` (open
``build/site/index.html``): the start-here page, one page per notebook, the claims table, the
design notes of ``docs/`` and the API reference from the docstrings.

Nothing is executed. Each notebook page shows the outputs a run already wrote (and the
interactive 3-D scenes it exported, as vtk.js pages in frames): the full run's
``build/executed-full/<name>.ipynb`` (``make figures``) where there is one, else the quick run's
``build/executed/<name>.ipynb`` (``make quick``, ``make test``), else the paired source without
outputs (its page says so). The build reads nothing from the network and the pages link no
script from one (no MathJax, ipywidgets or require.js from a CDN), so the site works offline.

The sources are assembled in ``build/site-src/`` (rebuilt each time) and Sphinx writes the HTML
to a temporary folder that replaces ``build/site/`` only when the build succeeded.
"""

from __future__ import annotations

import json
import pkgutil
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import studyutils
from studyutils.study import claims, paths

SITE_DIR = paths.BUILD_DIR / "site"
SOURCE_DIR = paths.BUILD_DIR / "site-src"
EXECUTED_DIRS = (("full", paths.BUILD_DIR / "executed-full"), ("quick", paths.BUILD_DIR / "executed"))
"""Where executed notebooks are looked for, best first: (mode, folder)."""

TITLE = "Spatial-temporal diffusion for sparse multibeam sonar: the study"

CONF = '''\
# Sphinx configuration of the study site, written by studyutils.study.site (do not edit).
project = {title!r}
extensions = ["myst_nb", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode"]
html_theme = {theme!r}
html_title = project
html_static_path = ["_static"]
exclude_patterns = ["_build"]
suppress_warnings = ["myst.header", "myst.xref_missing", "misc.highlighting_failure", "toc.not_included",
                     "docutils", "autodoc", "ref.python", "mystnb.unknown_mime_type", "myst.strikethrough",
                     "app.add_node", "epub.unknown_project_files"]
nb_execution_mode = "off"
nb_output_stderr = "remove"
nb_merge_streams = True
nb_ipywidgets_js = {{}}
# widget views (progress bars) need ipywidgets' JavaScript from a CDN: show their text instead
nb_mime_priority_overrides = [("html", "application/vnd.jupyter.widget-view+json", None),
                              ("html", "application/vnd.jupyter.widget-state+json", None)]
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3
autodoc_default_options = {{"members": True, "undoc-members": False}}
autodoc_typehints = "description"
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_ivar = True  # dataclass attributes: fields of the class, not a second description
html_show_sourcelink = False
html_favicon = "_static/favicon.png"
'''


@dataclass
class Page:
    """A notebook page of the site: the notebook and where its outputs come from."""

    name: str
    mode: str  # "full", "quick" or "source" (no outputs)
    path: Path


class SiteError(RuntimeError):
    """The site cannot be built (missing tool, Sphinx error); the message says why."""


def reading_order() -> list[str]:
    """The notebooks in the order ``docs/start_here.md`` reads them, then any it does not list."""
    names = [p.stem for p in sorted(paths.NOTEBOOKS_DIR.glob("*.py"))]
    start = paths.ROOT / "docs" / "start_here.md"
    listed = re.findall(r"^\|\s*\d+\s*\|\s*`([a-z0-9_]+)`", start.read_text(), re.M) if start.is_file() else []
    return [n for n in listed if n in names] + [n for n in names if n not in listed]


def notebook_pages(executed_dirs=EXECUTED_DIRS) -> list[Page]:
    """Each notebook with the best outputs there are (:data:`EXECUTED_DIRS`), in reading order."""
    pages = []
    for name in reading_order():
        for mode, folder in executed_dirs:
            path = Path(folder) / f"{name}.ipynb"
            if path.is_file():
                pages.append(Page(name, mode, path))
                break
        else:
            pages.append(Page(name, "source", paths.NOTEBOOKS_DIR / f"{name}.py"))
    return pages


_NOTES = {
    "full": "This page shows the outputs of the study's full-mode run (`make figures`), rendered without re-running.",
    "quick": ("This page shows a quick-mode run (`make quick` or `make test`: small presets, a minute or two). "
              "Its first cells show the committed full-mode results from `figures/`; the cells after them "
              "recompute at the quick preset, so their numbers are not the study's."),
    "source": ("This notebook has not been run on this machine, so the page shows its code without outputs. "
               "`make figures` (or `make quick`) runs it; `figures/` holds its committed results."),
}


def scenes(page: Page) -> list[Path]:
    """The interactive 3-D scenes the run behind ``page`` wrote (``scenes/`` beside its executed
    notebook, :func:`studyutils.study.render.export_scene`), the ones its code names."""
    if page.mode == "source":
        return []
    folder = page.path.parent / "scenes"
    code = page.path.read_text()
    return [p for p in sorted(folder.glob("*.html")) if f'scene=\\"{p.stem}\\"' in code or f'scene="{p.stem}"' in code]


SCENE_HEIGHT_PX = 560


def _notebook(page: Page, scene_names: list[str]) -> dict:
    """The notebook as JSON with a note on its outputs after its title cell and each interactive
    scene (``scene_names``, copied to ``_static/scenes/``) after the cell that made it."""
    import jupytext
    import nbformat

    nb = jupytext.read(page.path) if page.mode == "source" else nbformat.read(page.path, as_version=4)
    for name in scene_names:
        at = next((i + 1 for i, c in enumerate(nb.cells) if c.cell_type == "code" and f'scene="{name}"' in c.source),
                  len(nb.cells))
        nb.cells.insert(at, nbformat.v4.new_markdown_cell(
            f"**Interactive 3-D scene** (drag to turn, scroll to zoom; vtk.js, the data in the page):\n\n"
            f'<iframe src="../_static/scenes/{name}.html" title="interactive 3-D scene {name}" width="100%" '
            f'height="{SCENE_HEIGHT_PX}" loading="lazy" style="border: 1px solid #ccc"></iframe>'))
    note = nbformat.v4.new_markdown_cell(f"```{{note}}\n{_NOTES[page.mode]}\n```")
    at = next((i + 1 for i, c in enumerate(nb.cells) if c.cell_type == "markdown"), 0)
    nb.cells.insert(at, note)
    nb.metadata.pop("widgets", None)  # widget state: only a CDN script could show it
    for cell in nb.cells:
        cell.metadata.pop("widgets", None)
    return nb


def _favicon(path: Path) -> None:
    """A 32 x 32 icon: a seabed profile in the colours of the depth maps."""
    import matplotlib.pyplot as plt
    import numpy as np

    x = np.linspace(0, 1, 32)
    bed = 0.55 + 0.18 * np.sin(2 * np.pi * (x + 0.1)) + 0.08 * np.sin(7 * np.pi * x)
    rows = np.linspace(1, 0, 32)[:, None]
    img = plt.get_cmap("viridis")(np.where(rows < bed[None, :], 0.15 + 0.7 * rows, 0.95))
    img[rows[:, 0] >= 0.92] = (0.85, 0.92, 1.0, 1.0)
    plt.imsave(path, img)


def _modules() -> dict[str, list[str]]:
    """The package's modules by subpackage, for the API reference."""
    groups: dict[str, list[str]] = {}
    for info in pkgutil.walk_packages(studyutils.__path__, "studyutils."):
        if info.name.endswith("__main__"):
            continue
        if info.ispkg:                                    # a package whose __init__ defines an API (cli)
            init = paths.ROOT.joinpath(*info.name.split(".")) / "__init__.py"
            if "__all__ = " not in init.read_text():
                continue
        parts = info.name.split(".")
        groups.setdefault(parts[1] if len(parts) > 2 else "studyutils", []).append(info.name)
    return groups


def _readme_parts() -> tuple[str, list[str]]:
    """The README's generated summary block and the figures it embeds."""
    text = (paths.ROOT / "README.md").read_text()
    m = re.search(r"<!-- summary:begin -->\n(.*?)<!-- summary:end -->", text, re.S)
    return (m.group(1).strip() if m else ""), re.findall(r"\]\((figures/[^)\s]+\.png)\)", text)


def _link_notebooks(text: str, prefix: str, names: list[str]) -> str:
    """Backticked notebook names in a docs page become links to their pages."""
    pattern = re.compile(r"(?<!\[)`(" + "|".join(map(re.escape, names)) + r")`(?!\])")
    return pattern.sub(lambda m: f"[`{m.group(1)}`]({prefix}notebooks/{m.group(1)}.ipynb)", text)


def assemble(src: Path = SOURCE_DIR, executed_dirs=EXECUTED_DIRS, theme: str = "furo") -> list[Page]:
    """Write the site's Sphinx sources to ``src`` (emptied first); returns the notebook pages."""
    import nbformat

    if src.exists():
        shutil.rmtree(src)
    (src / "notebooks").mkdir(parents=True)
    (src / "docs").mkdir()
    (src / "api").mkdir()
    (src / "figures").mkdir()
    (src / "_static").mkdir()
    (src / "conf.py").write_text(CONF.format(title=TITLE, theme=theme))
    _favicon(src / "_static" / "favicon.png")

    pages = notebook_pages(executed_dirs)
    names = [p.name for p in pages]
    (src / "_static" / "scenes").mkdir()
    for page in pages:
        found = scenes(page)
        for scene in found:
            shutil.copy2(scene, src / "_static" / "scenes" / scene.name)
        nbformat.write(_notebook(page, [p.stem for p in found]), src / "notebooks" / f"{page.name}.ipynb")

    docs = sorted((paths.ROOT / "docs").glob("*.md"))
    for doc in docs:
        (src / "docs" / doc.name).write_text(_link_notebooks(doc.read_text(), "../", names))

    rows = claims.summary()
    held = sum(r["holds"] is True for r in rows)
    table = claims.markdown(rows)
    table = _link_notebooks(table, "", names)
    (src / "claims.md").write_text(
        "# The paper's claims, checked\n\nGenerated from the figure JSONs in `figures/` "
        "(`python -m studyutils claims`); each row names the notebook and the commit its numbers come "
        "from. Absolute values are this study's own (its own terrains, sonar and ground truth): compare "
        "orderings with the paper, not numbers.\n\n" + table)

    groups = _modules()
    for group, mods in sorted(groups.items()):
        body = "\n".join(f"## `{m}`\n\n```{{eval-rst}}\n.. automodule:: {m}\n```\n" for m in sorted(mods))
        (src / "api" / f"{group}.md").write_text(f"# `studyutils.{group}`\n\n{body}" if group != "studyutils"
                                                 else f"# `studyutils`\n\n{body}")
    (src / "api" / "index.md").write_text(
        "# API reference\n\nFrom the package's docstrings.\n\n```{toctree}\n:maxdepth: 1\n\n"
        + "\n".join(sorted(groups)) + "\n```\n")

    summary, pngs = _readme_parts()
    for png in pngs:
        if (paths.ROOT / png).is_file():
            shutil.copy2(paths.ROOT / png, src / "figures" / Path(png).name)
    images = "\n\n".join(f"![{Path(p).stem}](figures/{Path(p).name})" for p in pngs if (paths.ROOT / p).is_file())
    modes = {m: sum(p.mode == m for p in pages) for m in ("full", "quick", "source")}
    other_docs = [d.stem for d in docs if d.stem != "start_here"]
    index = f"""# {TITLE}

A reproduction, as working software, of "Spatial-temporal Diffusion Model for Underwater Scene
Reconstruction with Application to AUV Navigation": simulated multibeam surveys, a local diffusion
model that densifies sparse sonar frames, its baselines, a probabilistic terrain map and an MPPI
planner. New here? Read [Start here](docs/start_here.md).

{summary}

{held} of {len(rows)} of the paper's claims hold in this reproduction ([the table](claims.md)).
Notebook pages: {modes['full']} from the full run, {modes['quick']} from a quick run,
{modes['source']} not run here.

{images}

```{{toctree}}
:caption: Start
:maxdepth: 1

docs/start_here
claims
```

```{{toctree}}
:caption: Notebooks
:maxdepth: 1

{chr(10).join(f"notebooks/{n}" for n in names)}
```

```{{toctree}}
:caption: Design notes
:maxdepth: 1

{chr(10).join(f"docs/{d}" for d in other_docs)}
```

```{{toctree}}
:caption: Reference
:maxdepth: 1

api/index
```
"""
    (src / "index.md").write_text(index)
    (src / "pages.json").write_text(json.dumps([{"name": p.name, "mode": p.mode, "from": str(p.path)} for p in pages],
                                               indent=1))
    return pages


def build(out: Path = SITE_DIR, src: Path = SOURCE_DIR, executed_dirs=EXECUTED_DIRS, quiet: bool = True) -> list[Page]:
    """Assemble the sources and build the HTML into ``out`` (replaced only on success)."""
    try:
        from sphinx.cmd.build import build_main
    except ImportError as err:  # pragma: no cover - the pinned environment has it
        raise SiteError(f"Sphinx is not installed ({err}); run `make setup`") from None
    pages = assemble(src, executed_dirs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".site-") as tmp:
        args = ["-b", "html", "-j", "1", "-d", str(Path(tmp) / ".doctrees"), *(["-q"] if quiet else []),
                str(src), str(Path(tmp) / "html")]
        if build_main(args) != 0:
            raise SiteError(f"sphinx-build failed on {src} (run `python -m sphinx -b html {src} /tmp/site` to see why)")
        if out.exists():
            shutil.rmtree(out)
        shutil.move(str(Path(tmp) / "html"), str(out))
    return pages
