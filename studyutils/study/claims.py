"""The summary of every paper claim the notebooks check: paper number, our number, holds or not.

Nothing here measures anything: each row reads the verdict and the numbers a notebook stored in
its figure JSON (``figures/<stem>.json``), so the table is only as fresh as the last
``make figures``. ``python -m studyutils claims`` writes ``claims_summary.{md,json,png}`` to the
figures folder and refreshes the table in the README between its ``claims:begin`` / ``claims:end``
markers; ``make figures`` runs it last. The claims themselves, each with the notebook JSON its
numbers come from, are :mod:`studyutils.study.claim_rows`'s.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from studyutils.study import figures, paths, plots
from studyutils.study.claim_rows import CLAIMS, Claim
from studyutils.study.config import get_preset


def _loader(folder: Path, commits: set | None = None):
    """``get(stem)``: the numbers of ``folder/<stem>.json``; each file read adds its commit (short
    hash, ``+dirty`` when the tree was not clean) to ``commits``."""
    cache: dict[str, dict] = {}

    def get(stem: str) -> dict:
        if stem not in cache:
            path = folder / f"{stem}.json"
            if not path.is_file():
                raise FileNotFoundError(f"{path} is missing: run its notebook (`make figures`)")
            data = json.loads(path.read_text())
            cache[stem] = data["numbers"]
            prov = data.get("provenance", {})
            if commits is not None and prov.get("git_commit"):
                commits.add(prov["git_commit"][:7] + ("+dirty" if prov.get("git_dirty") else ""))
        return cache[stem]

    return get


def summary(folder: Path | None = None) -> list[dict]:
    """One row per claim: source, claim, paper, ours, holds (True / False / why not checked), notebook,
    and the commit of the figure JSON(s) its numbers come from."""
    folder = Path(folder or paths.figures_dir())
    rows = []
    for c in CLAIMS:
        commits: set[str] = set()
        get = _loader(folder, commits)
        try:
            ours, holds = c.ours(get), c.holds(get)
        except FileNotFoundError as err:
            ours, holds = "not run", f"not checked ({err})"
        except KeyError as err:
            ours, holds = "not run", f"not checked (no {err} in the notebook's numbers)"
        rows.append({"source": c.source, "claim": c.claim, "paper": c.paper, "ours": ours, "holds": holds,
                     "notebook": c.notebook, "commit": ", ".join(sorted(commits)) or "-"})
    return rows


def _mark(holds) -> str:
    return "holds" if holds is True else "**not reproduced**" if holds is False else str(holds)


def markdown(rows: list[dict]) -> str:
    lines = ["| paper | claim | paper's numbers | ours | verdict | notebook | commit |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['source']} | {r['claim']} | {r['paper']} | {r['ours']} | {_mark(r['holds'])} | `{r['notebook']}` "
              f"| {r.get('commit', '-')} |" for r in rows]
    held = sum(r["holds"] is True for r in rows)
    failed = sum(r["holds"] is False for r in rows)
    lines.append(f"\n{held} of {len(rows)} claims hold, {failed} are not reproduced, "
                 f"{len(rows) - held - failed} were not checked.")
    return "\n".join(lines) + "\n"


HEADLINES = (
    "URTerrain: ours beats LiDiff (CD and FS-0.5)",
    "RMTerrain: ours beats LiDiff (CD and FS-0.5)",
    "URTerrain: ours is the best method (lowest CD, highest FS-0.5; GP and Grad-PU included)",
    "RMTerrain: ours is the best method (lowest CD, highest FS-0.5; GP and Grad-PU included)",
    "both attentions help most (Ours (paper) best of the four)",
    "the trained Ours (paper) relies on its attention: switched off at test time, CD rises",
    "URTerrain, 1,000 returns: with 4 past frames ours beats GP and single-frame LiDiff (CD with paired 90 % CI "
    "below 0, and FS-0.5)",
    "RMTerrain, 1,000 returns: with 4 past frames ours beats GP and single-frame LiDiff (CD with paired 90 % CI "
    "below 0, and FS-0.5)",
    "real data: ours beats the raw input and Mid-I",
    "ours has the largest low-error area of the depth-error map",
    "planning on ours' map: shortest and smoothest path (of the learned maps)",
    "Ours' terrain map, fused with the diffusion spread, is calibrated: the true depth lies within 1 / 2 map std in "
    "68.3 / 95.4 % (+- 10 / 5 points) of the cells",
    "closed loop (sonar -> Ours -> map -> MPPI, unmapped tile): every run reaches the goal without a collision",
    "the whole loop fits the 1 s sonar period",
)
"""The claims the README's summary lists first (:func:`headlines`), in this order."""


def headlines(rows: list[dict]) -> str:
    """The README's short results summary: one line per claim of :data:`HEADLINES`, its verdict and
    our numbers, generated from ``rows`` (:func:`summary`) so that it never goes stale."""
    by_claim = {r["claim"]: r for r in rows}
    lines = []
    for claim in HEADLINES:
        r = by_claim.get(claim)
        if r is not None:
            lines.append(f"* **{r['source']}, {r['claim']}: {_mark(r['holds']).strip('*')}.** {r['ours']} "
                         f"(`{r['notebook']}`).")
    return "\n".join(lines) + "\n"


def runtime(folder: Path | None = None) -> str:
    """The README's runtime paragraph (Table IV), from ``tab4_runtime.json`` and ``tab4_runtime_steps.json``."""
    folder = Path(folder or paths.figures_dir())
    try:
        t4_doc = json.loads((folder / "tab4_runtime.json").read_text())
        t4 = t4_doc["numbers"]
        steps = json.loads((folder / "tab4_runtime_steps.json").read_text())["numbers"]
    except FileNotFoundError:
        return "*`tab4_runtime` has not been run: no runtime numbers yet.*\n"
    b, paper = t4["bench"], t4["paper"]
    ms = lambda k: f"{b[k]['median_ms']:,.1f}"  # noqa: E731
    w, n = steps["chosen"]
    model = get_preset(t4_doc["provenance"]["preset"]).model
    study = steps["sweep"].get(f"w={model.guidance:g},steps={model.sample_steps}")
    mppi = " / ".join(ms(f"mppi K={k}") for k in (512, 1024, 2048) if f"mppi K={k}" in b)
    cpu = f"{b['encoder']['processor']}; " if b["encoder"].get("processor") else ""
    text = (f"On one thread of a {b['encoder']['cpus']}-core CPU ({cpu}`figures/tab4_runtime.json`; the paper's numbers on "
            f"an RTX 4090 in brackets): encoder {ms('encoder')} ms ({paper['encoder'][0]}), sampler {ms('sampler')} ms "
            f"at the fast setting, w = {w:g} and {n} steps ({paper['sampler'][0]}), terrain update with occupancy "
            f"{ms('terrain')} ms ({paper['terrain'][0]}), MPPI cycle {mppi} ms at K = 512 / 1024 / 2048 "
            f"({paper['mppi'][0]}, K not given). The whole loop takes {t4['loop_ms']:,.0f} ms per frame, "
            f"{'inside' if t4['loop_ms'] < 1000 else 'over'} the 1 s sonar period.")
    if study:
        text += (f" At the study's setting (w = {model.guidance:g}, {model.sample_steps} steps), which the tables use, "
                 f"the sampler takes "
                 f"{1000 * study['s_per_frame']:,.0f} ms per frame")
        text += f"; with OctoMap (rays' last 5 m) the terrain update takes {ms('terrain (OctoMap)')} ms." \
            if "terrain (OctoMap)" in b else "."
    if "sampler (distilled)" in b and "distilled_loop_ms" in t4:
        text += (f" The distilled sampler (one network evaluation, `distilled_sampler`) takes {ms('sampler (distilled)')} ms "
                 f"per frame; with it, the terrain update and MPPI at K = 2048 the loop takes "
                 f"{t4['distilled_loop_ms']:,.0f} ms")
        if "sampler (distilled, 2 threads)" in b and "distilled_loop_2threads_ms" in t4:
            text += (f", or {t4['distilled_loop_2threads_ms']:,.0f} ms with the sampler's KD-tree queries on both "
                     f"cores ({ms('sampler (distilled, 2 threads)')} ms; the same points)")
        text += "."
    return text + _run_record(folder) + "\n"


def _run_record(folder: Path) -> str:
    """A sentence on the last full run of every notebook (``figures/make_figures.json``), or none."""
    try:
        n = json.loads((folder / "make_figures.json").read_text())["numbers"]
    except FileNotFoundError:
        return ""
    start = "with nothing cached" if n["nothing_cached"] else f"with {n['cache_files_at_start']:,} cache files present"
    return (f" The last full run of every notebook (`make figures`, `figures/make_figures.json`) took "
            f"{n['wall_s'] / 60:,.0f} min of wall time in {n['jobs']} lanes, {start} (target: "
            f"{n['target_s'] / 60:,.0f} min from nothing cached).")


def verdict(notebook: str, folder: Path | None = None) -> str:
    """The claims ``notebook`` checks, as Markdown: one line per claim with its verdict, our numbers
    and the paper's, from the figure JSONs in ``folder`` (default: this run's figures folder).
    Empty when the notebook checks no claim of the table."""
    rows = [r for r in summary(folder) if r["notebook"] == notebook]
    if not rows:
        return ""
    lines = [f"**Verdict** ({sum(r['holds'] is True for r in rows)} of {len(rows)} claims hold; the numbers are "
             f"this package's own simulation and sonar, so compare orderings with the paper, not absolute values):", ""]
    for r in rows:
        lines.append(f"- {_mark(r['holds'])}: {r['claim']}. Ours: {r['ours']}. Paper: {r['paper']}.")
    return "\n".join(lines)


def show_verdict(notebook: str, folder: Path | None = None) -> str:
    """Display :func:`verdict` in a notebook (and return it)."""
    from IPython.display import Markdown, display

    text = verdict(notebook, folder) or f"*`{notebook}` checks no claim of the claims table.*"
    display(Markdown(text))
    return text


def _preset(path: Path) -> str | None:
    """The preset a figure JSON was made with (from its provenance), if the file exists."""
    for p in (path, *sorted(path.parent.glob(path.stem + "_*.json"))):
        if p.is_file():
            return json.loads(p.read_text()).get("provenance", {}).get("preset")
    return None


def write(folder: Path | None = None, readme: Path | None = None) -> list[dict]:
    """Write ``claims_summary.{md,json,png}`` to ``folder`` and refresh the README's table."""
    import matplotlib.pyplot as plt

    folder = Path(folder or paths.figures_dir())
    rows = summary(folder)
    presets = sorted({p for p in (_preset(folder / f"{c.notebook}.json") for c in CLAIMS) if p})
    table = f"Preset of the figures: {', '.join(presets) or 'none run'}.\n\n" + markdown(rows)
    (folder / "claims_summary.md").write_text("# Paper claims, checked\n\n" + table)
    fig = plots.table_figure([[r["source"], r["claim"][:58], r["ours"][:58], _mark(r["holds"]).strip("*")[:30]]
                              for r in rows], ["paper", "claim", "ours", "verdict"],
                             title="Paper claims against this reproduction", col_width=4.2)
    figures.save_figure(fig, "claims_summary", {"claims": rows}, folder=folder)
    plt.close(fig)
    readme = Path(readme or paths.ROOT / "README.md")
    if readme.is_file():
        text = readme.read_text()
        for marker, block in (("claims", table), ("summary", headlines(rows)), ("runtime", runtime(folder))):
            pattern = re.compile(rf"(<!-- {marker}:begin -->\n).*?(<!-- {marker}:end -->)", re.S)
            text = pattern.sub(lambda m: m.group(1) + block + m.group(2), text)
        readme.write_text(text)
    return rows


def show_committed(notebook: str, limit: int = 4, folder: Path | None = None) -> list[Path]:
    """Show a notebook's committed results before anything runs: its first ``limit`` PNGs from
    ``figures/`` with the commit that made them, and its verdicts from the claims table.

    So a reader who opens the notebook sees what a full run gives without running it; the cells
    below recompute every number (and, outside quick mode, rewrite these files).
    """
    from IPython.display import Image, Markdown, display

    folder = Path(folder or figures.COMMITTED_DIR)
    pngs = figures.committed(notebook, folder)
    if not pngs:
        display(Markdown(f"*No committed figure of `{notebook}` in `{folder}`: run the notebook (or `make figures`).*"))
        return []
    prov = {}
    meta = pngs[0].with_suffix(".json")
    if meta.is_file():
        prov = json.loads(meta.read_text()).get("provenance", {})
    display(Markdown(f"**Committed results** ({prov.get('preset', '?')} preset, commit "
                     f"`{str(prov.get('git_commit', '?'))[:7]}`; {len(pngs)} figure(s) in `figures/`, the first "
                     f"{min(limit, len(pngs))} shown):"))
    for png in pngs[:limit]:
        display(Markdown(f"`{png.name}`"))
        display(Image(filename=str(png)))
    text = verdict(notebook, folder)
    if text:
        display(Markdown(text))
    return pngs[:limit]


__all__ = ["CLAIMS", "Claim", "headlines", "markdown", "runtime", "show_committed", "show_verdict",
           "summary", "verdict", "write"]
