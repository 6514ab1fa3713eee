"""The paper's claims the notebooks check, one :class:`Claim` each (:data:`CLAIMS`).

Each row names where the paper makes the claim, the paper's numbers, how to read ours and the
notebook's verdict from that notebook's figure JSON, and the notebook; :mod:`studyutils.study.claims`
builds the summary table from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Claim:
    source: str
    """Where the paper makes the claim."""
    claim: str
    paper: str
    """The paper's numbers behind it."""
    ours: Callable[[Callable[[str], dict]], str]
    """Our numbers, formatted, from the notebooks' JSON (``get(stem)`` -> its numbers)."""
    holds: Callable[[Callable[[str], dict]], bool | str]
    """The notebook's verdict: True, False, or a string saying why it was not checked."""
    notebook: str


def _t1(get, fam, m):
    return get("tab1_reconstruction")["summary"][fam].get(m)


def _cd(get, fam, methods_):
    parts = []
    for m in methods_:
        r = _t1(get, fam, m)
        parts.append(f"{m} {r['cd_mean']:.3f}/{r['fscore_mean']:.3f}" if r else f"{m} not run")
    return ", ".join(parts)


def _t2(get, methods_):
    summ = get("tab2_ablation_claims")["summary"]
    return ", ".join(f"{m} {summ[m]['cd_mean']:.3f}/{summ[m]['fscore_mean']:.3f}" for m in methods_)


def _paired(get, fam, other) -> str:
    """``; paired CD ours - other +x (90 % CI lo .. hi)`` from tab1's claims, when it has them."""
    p = get("tab1_reconstruction_claims").get("paired", {}).get(f"{fam}: ours - {other}")
    if not p:
        return ""
    lo, hi = p["cd_ci90_m"]
    return f"; paired CD {p['cd_mean_diff_m']:+.4f} m (90 % CI {lo:+.4f} .. {hi:+.4f})"


def _spread(get, fam) -> str:
    """LiDiff's CD minus ours beside the second training runs' differences (tab1's replicas)."""
    claims = get("tab1_reconstruction_claims")
    summ = get("tab1_reconstruction")["summary"][fam]
    reps = [v for v in claims.get("replicas", {}).values() if v["family"] == fam]
    margin = f"margin {summ['lidiff']['cd_mean'] - summ['ours']['cd_mean']:+.4f} m"
    if not reps:
        return margin + "; no second training run"
    text = margin + "; run2 - table: " + ", ".join(f"{v['method']} {v['cd_diff_m']:+.4f}" for v in reps)
    pair = claims.get("second_runs_ours_minus_lidiff", {}).get(fam)
    if pair:
        lo, hi = pair["cd_ci90_m"]
        text += f"; run2s ours - LiDiff {pair['cd_diff_m']:+.4f} (90 % CI {lo:+.4f} .. {hi:+.4f})"
    return text


def _pretrained(get) -> str:
    """RMTerrain-like test CD / FS of Ours (paper) and LiDiff as trained for Table I, UR-trained, and
    UR-trained then fine-tuned on RM (tab1_diagnostics' pre-training section), and its - LiDiff fine-tuned."""
    runs = get("tab1_diagnostics_pretraining")["runs"]
    short = {"RM-trained (Table I)": "RM-trained", "UR-trained": "UR-trained", "UR-trained, RM fine-tuned": "fine-tuned"}
    parts = [f"{s_} ours (paper) {runs[f'ours_paper/{name}']['cd_mean']:.3f}/{runs[f'ours_paper/{name}']['fscore_mean']:.3f}, lidiff "
             f"{runs[f'lidiff/{name}']['cd_mean']:.3f}/{runs[f'lidiff/{name}']['fscore_mean']:.3f}"
             for name, s_ in short.items()]
    p = get("tab1_diagnostics_claims")["pretrained_ours_minus_lidiff"]["UR-trained, RM fine-tuned"]
    lo, hi = p["cd_ci90_m"]
    return "; ".join(parts) + f"; fine-tuned paired CD {p['cd_diff_m']:+.4f} m (90 % CI {lo:+.4f} .. {hi:+.4f})"


def _called_ratio(den: dict) -> str:
    """Ours' largest one-step ratio at the steps the study's sampler calls, and the yardstick below."""
    t_min = min(den["solver_steps_t"][str(den["study_steps"])])
    ours = [r for r in den["denoising"]["ours"] if r["t"] >= t_min]
    below = [r for r in den["denoising"]["ours"] if r["t"] < t_min]
    bound = {r["t"]: r["ratio"] for r in den["local_plane_bound"]}
    text = f"max {max(r['ratio'] for r in ours):.2f} at t >= {t_min}"
    if below:
        text += "; below: " + ", ".join(f"t={r['t']} {r['ratio']:.2f} (yardstick {bound[r['t']]:.2f})" for r in below)
    return text


def _two_runs(get) -> str:
    """Each Table II variant's test CD in its two runs, and its two-run mean minus LiDiff's."""
    runs = get("tab2_ablation_claims")["two_runs"]
    if not runs:
        return "no second training runs"
    parts = []
    for m, v in runs.items():
        text = f"{m} {v['run1_cd_mean']:.4f} / {v['run2_cd_mean']:.4f}"
        if "minus_lidiff_cd_m" in v:
            lo, hi = v["minus_lidiff_ci90_m"]
            text += f" (mean - LiDiff {v['minus_lidiff_cd_m']:+.4f}, CI {lo:+.4f} .. {hi:+.4f})"
        parts.append(text)
    return ", ".join(parts)


def _distilled(get, splits, returns: str) -> str:
    """The distilled sampler's paired CD difference from the study sampler per set and split, and its time."""
    d = get("distilled_sampler_claims")
    parts = []
    for fam in ("ur", "rm"):
        for split in splits:
            p = d["paired"][f"{fam}/{split}/{returns}: distilled - study"]
            parts.append(f"{fam} {split} {100 * p['rel']:+.2f} % (CI {100 * p['rel_ci90'][0]:+.2f} .. "
                         f"{100 * p['rel_ci90'][1]:+.2f})")
    ms = d["ms_per_frame"]
    return ", ".join(parts) + f"; {ms['distilled']:.0f} vs {ms['study']:.0f} ms per frame"


def _context_claim(name: str, claim: str, part: str, verdicts: tuple) -> "Claim":
    """A claim of the temporal-context benchmark on survey ``name``: it holds when every one of
    ``verdicts`` (keys of ``temporal_context_claims`` after ``"<name>, "``) holds."""
    return Claim("(beyond the paper)", f"{name[:2]}Terrain{claim}", "-", lambda g: _context(g, name, part),
                 lambda g: _all(g, "temporal_context_claims", tuple(f"{name}, {v}" for v in verdicts)),
                 "temporal_context")


def _t2_sparse(get, labels) -> str:
    """Table II's sparse section: CD of each model and its paired difference to LiDiff."""
    c = get("tab2_ablation_claims")
    rows, paired = c.get("sparse", {}), c.get("sparse_paired", {})
    parts = [f"LiDiff {rows['LiDiff']['cd_mean']:.3f}"] if "LiDiff" in rows else []
    for k in labels:
        if k in paired:
            p = paired[k]
            parts.append(f"{k} {rows[k]['cd_mean']:.3f} ({p['mean_diff_m']:+.3f}, CI {p['ci90_m'][0]:+.3f} .. "
                         f"{p['ci90_m'][1]:+.3f})")
    return ", ".join(parts) or "not run"


def _all(get, stem, keys):
    """True when every verdict holds; a verdict that was not checked says so; else False."""
    got = [get(stem)["verdicts"][k] for k in keys]
    for v in got:
        if isinstance(v, str):
            return v
    return all(got)


def _v(stem, key):
    return lambda get: get(stem)["verdicts"][key]


def _context(get, name: str, key: str) -> str:
    """The temporal-context benchmark's numbers behind one of its claims (``temporal_context_claims``)."""
    e = get("temporal_context_claims")["explain"].get(name)
    if not e:
        return "no context model at this preset"
    ci = lambda p: f"{p['mean_diff_m']:+.3f} m (90 % CI {p['ci90_m'][0]:+.3f} .. {p['ci90_m'][1]:+.3f})"  # noqa: E731
    if key == "gp_lidiff":
        return f"paired CD vs GP {ci(e['ours_vs_gp'])}, vs LiDiff {ci(e['ours_vs_lidiff'])}"
    if key == "oracle":
        return f"gain over LiDiff: oracle {e['oracle_gain_m']:+.3f} m, ours + context {e['ours_gain_m']:+.3f} m"
    if key == "dense":
        if "dense_vs_lidiff" not in e:
            return "not measured"
        names = {"ours_k4": "ours + 4 past", "ours_paper_k0": "ours (paper)", "lidiff_k0": "LiDiff",
                 "lidiff_k4": "LiDiff + 4 past"}
        return (", ".join(f"{names.get(k, k)} {v:.3f}" for k, v in e["dense_cd_m"].items())
                + f"; vs LiDiff {ci(e['dense_vs_lidiff'])}, "
                f"vs Ours (paper) {ci(e['dense_vs_ours_paper'])}")
    if key == "holes":
        return "; ".join(f"{h}: hole-region CD vs LiDiff {ci(e[f'holes_{h}'])}" for h in ("sector", "edge"))
    return f"elsewhere {ci(e['control_elsewhere'])}, none {ci(e['switched_off'])}" + (
        f"; two-run spread {e['run_spread_m']:.4f} m" if "run_spread_m" in e else "")


CLAIMS = [
    Claim("Table I", "URTerrain: ours beats LiDiff (CD and FS-0.5)", "CD/FS ours 0.718/0.900, LiDiff 0.845/0.871",
          lambda g: _cd(g, "ur", ["ours", "lidiff"]) + _paired(g, "ur", "lidiff"),
          _v("tab1_reconstruction_claims", "ur: ours beats LiDiff (CD and FS)"),
          "tab1_reconstruction"),
    Claim("Table I", "RMTerrain: ours beats LiDiff (CD and FS-0.5)", "CD/FS ours 1.281/0.897, LiDiff 1.375/0.849",
          lambda g: _cd(g, "rm", ["ours", "lidiff"]) + _paired(g, "rm", "lidiff"),
          _v("tab1_reconstruction_claims", "rm: ours beats LiDiff (CD and FS)"),
          "tab1_reconstruction"),
    *[Claim("(beyond the paper)", f"{name}: ours' CD margin over LiDiff exceeds the spread between two training runs",
            "-", lambda g, fam=fam: _spread(g, fam),
            _v("tab1_reconstruction_claims",
               f"{fam}: (beyond the paper) ours' CD margin over LiDiff exceeds the spread between two training runs"),
            "tab1_reconstruction") for fam, name in (("ur", "URTerrain"), ("rm", "RMTerrain"))],
    Claim("(beyond the paper)", "RMTerrain: pre-trained on URTerrain and fine-tuned alike, Ours (paper) beats LiDiff (CD with "
          "its paired 90 % CI below 0, and FS-0.5)", "-", _pretrained,
          _v("tab1_diagnostics_claims", "rm: (beyond the paper) pre-trained on URTerrain and fine-tuned, Ours (paper) "
             "beats LiDiff (CD, paired CI below 0, and FS)"), "tab1_diagnostics"),
    Claim("(beyond the paper)", "RMTerrain: pre-trained on URTerrain and fine-tuned, Ours (paper) is the best method "
          "(lowest CD, highest FS-0.5; Table I's methods, the study's Ours and the fine-tuned LiDiff)", "-",
          lambda g: _pretrained(g).split("; fine-tuned paired")[0].split("; ")[-1] + "; " + _cd(g, "rm", ["gp", "gradpu", "mid_i"]),
          _v("tab1_diagnostics_claims", "rm: (beyond the paper) pre-trained on URTerrain and fine-tuned, Ours (paper) "
             "best of every method (CD and FS)"), "tab1_diagnostics"),
    Claim("Table I", "URTerrain: local diffusion (LiDiff, ours) beats the normalising methods (CD)",
          "CD PUDM 1.009, Grad-PU 21.5, PoinTr 15.2 vs 0.718-0.845",
          lambda g: _cd(g, "ur", ["pudm", "gradpu", "pointr"]),
          _v("tab1_reconstruction_claims", "ur: local diffusion beats normalising"), "tab1_reconstruction"),
    Claim("Table I", "RMTerrain: local diffusion (LiDiff, ours) beats the normalising methods (CD)",
          "CD PUDM 1.320, Grad-PU 34.3, PoinTr 30.9 vs 1.281-1.375",
          lambda g: _cd(g, "rm", ["pudm", "gradpu", "pointr"]),
          _v("tab1_reconstruction_claims", "rm: local diffusion beats normalising"), "tab1_reconstruction"),
    Claim("Table I", "URTerrain: ours beats Mid-I (gated input)", "CD Mid-I 0.823 (FS out of range)",
          lambda g: _cd(g, "ur", ["ours", "mid_i"]), _v("tab1_reconstruction_claims", "ur: ours beats gated Mid-I (CD and FS)"),
          "tab1_reconstruction"),
    Claim("Table I", "URTerrain: ours is the best method (lowest CD, highest FS-0.5; GP and Grad-PU included)",
          "CD/FS ours 0.718/0.900, best other 0.823 (Mid-I) / 0.871 (LiDiff)",
          lambda g: _cd(g, "ur", ["ours", "gp", "gradpu", "mid_i", "lidiff", "gt_clean"]),
          _v("tab1_reconstruction_claims", "ur: ours best of every method run (CD and FS)"), "tab1_reconstruction"),
    Claim("Table I", "RMTerrain: ours is the best method (lowest CD, highest FS-0.5; GP and Grad-PU included)",
          "CD/FS ours 1.281/0.897; Mid-I's CD 1.103 is lower in the paper itself, best other FS 0.889 (PUDM)",
          lambda g: _cd(g, "rm", ["ours", "gp", "gradpu", "mid_i", "lidiff", "gt_clean"]),
          _v("tab1_reconstruction_claims", "rm: ours best of every method run (CD and FS)"), "tab1_reconstruction"),
    Claim("(beyond the paper)", "URTerrain: ours beats its own gated input on every frame, at 1,000 returns, "
          "4,000 and the whole ping", "-",
          lambda g: ", ".join(f"{k}: {v['frames_better']}/{v['frames']} frames ({v['mean_cd_change_m']:+.3f} m)"
                              for k, v in g("tab1_diagnostics_claims")["ours_vs_gated_input"].items()),
          _v("tab1_diagnostics_claims", "ur: (beyond the paper) ours beats its gated input on every frame at every density"),
          "tab1_diagnostics"),
    Claim("(sanity, not in the paper)", "URTerrain: ours' one-step denoising beats doing nothing at every t "
          "(validation frames)", "-",
          lambda g: "max ratio " + f"{max(r['ratio'] for r in g('tab1_diagnostics_denoising')['denoising']['ours']):.2f}",
          _v("tab1_diagnostics_claims", "ur: (sanity) ours' one-step denoising ratio below 1 at every t (validation)"),
          "tab1_diagnostics"),
    Claim("(sanity, not in the paper)", "URTerrain: ours' one-step denoising beats doing nothing at every t the "
          "study's sampler calls (validation frames; below them, the local-plane yardstick)", "-",
          lambda g: _called_ratio(g("tab1_diagnostics_denoising")),
          _v("tab1_diagnostics_claims", "ur: (sanity) ours' one-step denoising ratio below 1 at every t the study's sampler calls"),
          "tab1_diagnostics"),
    Claim("(sanity, not in the paper)", "URTerrain: the reverse process improves on its start x_T (CD)",
          "-", lambda g: _cd(g, "ur", ["ours", "x_t"]),
          _v("tab1_reconstruction_claims", "ur: (sanity, not in the paper) ours beats its start x_T in CD"),
          "tab1_reconstruction"),
    Claim("(sanity, not in the paper)", "RMTerrain: the reverse process improves on its start x_T (CD)",
          "-", lambda g: _cd(g, "rm", ["ours", "x_t"]),
          _v("tab1_reconstruction_claims", "rm: (sanity, not in the paper) ours beats its start x_T in CD"),
          "tab1_reconstruction"),
    Claim("Table II", "spatial attention helps (Ours-S beats LiDiff)", "CD 0.724 vs 0.845, FS 0.877 vs 0.871",
          lambda g: _t2(g, ("ours_s", "lidiff")),
          _v("tab2_ablation_claims", "spatial attention helps (Ours-S beats LiDiff, CD and FS)"), "tab2_ablation"),
    Claim("Table II", "temporal attention helps (Ours-T beats LiDiff)", "CD 0.729 vs 0.845, FS 0.875 vs 0.871",
          lambda g: _t2(g, ("ours_t", "lidiff")),
          _v("tab2_ablation_claims", "temporal attention helps (Ours-T beats LiDiff, CD and FS)"), "tab2_ablation"),
    Claim("Table II", "both attentions help most (Ours (paper) best of the four)", "CD 0.718, FS 0.900",
          lambda g: _t2(g, ("ours_paper", "ours_s", "ours_t", "lidiff")),
          _v("tab2_ablation_claims", "both help most (Ours (paper) best in CD and FS)"), "tab2_ablation"),
    Claim("(beyond the paper)", "the trained Ours (paper) relies on its attention: switched off at test time, CD rises",
          "-", lambda g: ", ".join(f"{k}: {v['mean_diff_m']:+.4f} m (CI {v['ci90_m'][0]:+.4f} .. {v['ci90_m'][1]:+.4f})"
                                   for k, v in g("tab2_ablation_claims")["switched_off"].items()),
          _v("tab2_ablation_claims", "(beyond the paper) the trained Ours (paper) relies on its attention (CD rises "
             "with both off, 90 % CI above 0)"), "tab2_ablation"),
    Claim("(beyond the paper)", "URTerrain, 1,000 returns per frame: the paper's temporal attention helps (Ours-T "
          "below LiDiff, paired 90 % CI below 0)", "-", lambda g: _t2_sparse(g, ("Ours-T", "Ours (paper)")),
          _v("tab2_ablation_claims", "(beyond the paper) at 1,000 returns the paper's temporal attention helps (Ours-T "
             "below LiDiff, 90 % CI below 0)"), "tab2_ablation"),
    Claim("(beyond the paper)", "URTerrain, 1,000 returns per frame: past frames in the condition help (Ours "
          "below LiDiff, paired 90 % CI below 0)", "-",
          lambda g: _t2_sparse(g, ("Ours, 4 past", "Ours, 0 past", "Ours, 4 past without temporal attention")),
          _v("tab2_ablation_claims", "(beyond the paper) at 1,000 returns past frames in the condition help (Ours "
             "below LiDiff, 90 % CI below 0)"), "tab2_ablation"),
    Claim("(beyond the paper)", "two training runs of every variant: each attention alone beats LiDiff in two-run "
          "mean CD (Ours-S and Ours-T, paired 90 % CI below 0)", "-", _two_runs,
          lambda g: _all(g, "tab2_ablation_claims", ("(beyond the paper) two runs each: Ours-S below LiDiff in mean CD (90 % CI below 0)",
                                                     "(beyond the paper) two runs each: Ours-T below LiDiff in mean CD (90 % CI below 0)")),
          "tab2_ablation"),
    Claim("(beyond the paper)", "two training runs of every variant: Ours (paper) has the lowest two-run mean CD of "
          "the four", "-",
          lambda g: ", ".join(f"{m} {v['cd_mean']:.4f}" for m, v in g("tab2_ablation_claims")["two_runs"].items()),
          _v("tab2_ablation_claims", "(beyond the paper) two runs each: Ours (paper) lowest mean CD of the four"),
          "tab2_ablation"),
    Claim("Fig. 4", "Mid-I fills obstacles: near relief it leaves the seabed more than ours", "qualitative",
          lambda g: ", ".join(f"{m} {100 * s:.1f} % off" for m, s in g("fig04_qualitative_claims")["share_off_in_relief"].items()
                              if m in ("mid_i", "ours")),
          _v("fig04_qualitative_claims", "Mid-I leaves the seabed near obstacles more than ours"), "fig04_qualitative"),
    Claim("Fig. 6", "deeper attention gives no significant improvement", "curve only",
          lambda g: ", ".join(f"depth {d}: {v['cd_mean']:.3f}" for d, v in g("fig06_sensitivity_claims")["summary"]["depth"].items()),
          _v("fig06_sensitivity_claims", "deeper attention: no significant improvement"), "fig06_sensitivity"),
    Claim("Fig. 6", "a larger voxel costs accuracy", "curve only",
          lambda g: ", ".join(f"{v} m: {r['cd_mean']:.3f}" for v, r in g("fig06_sensitivity_claims")["summary"]["voxel_m"].items()),
          _v("fig06_sensitivity_claims", "larger voxel costs accuracy"), "fig06_sensitivity"),
    Claim("Fig. 6", "the guidance weight has an interior optimum (paper: w = 6)", "best at w = 6",
          lambda g: f"best at w = {g('fig06_sensitivity_claims')['best_guidance']}",
          _v("fig06_sensitivity_claims", "guidance weight has an interior optimum"), "fig06_sensitivity"),
    Claim("Fig. 6", "a smaller voxel gives no significant improvement", "curve only",
          lambda g: ", ".join(f"{v} m: {r['cd_mean']:.3f}" for v, r in g("fig06_sensitivity_claims")["summary"]["voxel_m"].items()),
          _v("fig06_sensitivity_claims", "smaller voxel: no significant improvement"), "fig06_sensitivity"),
    Claim("Sec. VII-B(3), Fig. 5", "real data: ours beats the raw input and Mid-I", "CD ours 0.809 m (other methods not given)",
          lambda g: ", ".join(f"{k} {g('fig05_realworld_claim')['cd_m'][k]:.3f}" for k in ("Ours", "Ours (paper)", "raw input", "Mid-I", "GP")),
          lambda g: g("fig05_realworld_claim")["holds"], "fig05_realworld"),
    Claim("Sec. VII-E(b)", "UR-trained model on RMTerrain: worse than RM-trained", "CD 1.908 vs 1.281",
          lambda g: " vs ".join(f"{g('crossdataset_claims')['summary'][k]['cd_mean']:.4f}" for k in ("ur->rm", "rm->rm"))
          + (" (paired 90 % CI of the difference {1:+.4f} .. {2:+.4f} m)".format(*g("crossdataset_claims")["ci90_ur_minus_rm_m"])
             if g("crossdataset_claims").get("ci90_ur_minus_rm_m") else ""),
          _v("crossdataset_claims", "transfer costs accuracy (UR->RM worse than RM->RM)"), "crossdataset"),
    Claim("Sec. VII-E(b)", "UR-trained model on RMTerrain still beats GP", "CD 1.908 vs GP 4.803",
          lambda g: " vs GP ".join(f"{g('crossdataset_claims')['summary'][k]['cd_mean']:.3f}" for k in ("ur->rm", "gp")),
          _v("crossdataset_claims", "UR-trained beats GP on RM"), "crossdataset"),
    Claim("Fig. 8", "ours has the largest low-error area of the depth-error map", "largest: ours",
          lambda g: ", ".join(f"{r[0]} {r[7]}" for r in g("fig07_fig08_global_ptm_table")["rows"][1:4]),
          lambda g: g("fig07_fig08_global_ptm_table")["claim_holds"], "fig07_fig08_global_ptm"),
    Claim("Fig. 9", "ours' map: depth and slope errors at least as good as the paper's shares",
          "depth < 1 m 74.2 %, slope < 0.25 rad 66.0 %",
          lambda g: f"{g('fig09_layer_errors_table')['rows'][1][2]}, {g('fig09_layer_errors_table')['rows'][1][6]}",
          lambda g: g("fig09_layer_errors_table")["claim_holds"], "fig09_layer_errors"),
    Claim("Table III", "planning on ours' map: shortest and smoothest path (of the learned maps)",
          "length 153.7 m (LiDiff 158.7), smoothness 13.97 (18.38)",
          lambda g: ", ".join(f"{m} {g('tab3_fig10_planning')['table'][m]['length_m']:.1f} m / "
                              f"{g('tab3_fig10_planning')['table'][m]['smoothness']:.2f}" for m in ("ours", "lidiff", "mid_i")),
          lambda g: g("tab3_fig10_planning")["claim_holds"], "tab3_fig10_planning"),
    Claim("(beyond the paper)", "Ours' terrain map, fused with the diffusion spread, is calibrated: the true "
          "depth lies within 1 / 2 map std in 68.3 / 95.4 % (+- 10 / 5 points) of the cells", "-",
          lambda g: ", ".join(f"{m} {100 * f['weighted']['calibration']['within_1sigma']:.1f} / "
                              f"{100 * f['weighted']['calibration']['within_2sigma']:.1f} %"
                              for m, f in g("fig09_layer_errors_calibration")["fusion"].items() if m != "ours_sonar"),
          _v("fig09_layer_errors_calibration",
             "ours: map std calibrated (68.3 % +- 10 within 1 std, 95.4 % +- 5 within 2 std)"), "fig09_layer_errors"),
    Claim("(beyond the paper)", "weighting Ours' points by their diffusion spread lowers the map's depth "
          "error (against one common variance)", "-",
          lambda g: ", ".join(f"{m} {f['weighted']['depth']['mean_abs_m']:.3f} vs {f['unweighted']['depth']['mean_abs_m']:.3f} m"
                              for m, f in g("fig09_layer_errors_calibration")["fusion"].items()
                              if m in ("ours", "lidiff")),
          _v("fig09_layer_errors_calibration", "ours: fusing with the diffusion spread lowers the map's depth error"),
          "fig09_layer_errors"),
    Claim("(beyond the paper)", "a calibrated per-cell std of Ours' map (fitted on one region, chosen on a "
          "second) covers 68.3 +- 2 / 95.4 +- 1.5 % of a third region's cells at 1 / 2 std", "-",
          lambda g: (lambda d: f"{d['chosen']}: {100 * d['scores']['test'][d['chosen']]['within_1sigma']:.1f} / "
                               f"{100 * d['scores']['test'][d['chosen']]['within_2sigma']:.1f} % (UR test), "
                               f"{100 * d['scores']['rm_test'][d['chosen']]['within_1sigma']:.1f} / "
                               f"{100 * d['scores']['rm_test'][d['chosen']]['within_2sigma']:.1f} % (RM tile); map's own "
                               f"{100 * d['scores']['test']['map']['within_1sigma']:.1f} / "
                               f"{100 * d['scores']['test']['map']['within_2sigma']:.1f} %")(g("fig09_layer_errors_calibrated")),
          _v("fig09_layer_errors_calibrated",
             "ours: calibrated std covers 68.3 +- 2 / 95.4 +- 1.5 % of the UR test cells at 1 / 2 std"), "fig09_layer_errors"),
    Claim("(beyond the paper)", "the calibrated std beats one common std on the test region: a narrower 2-std "
          "interval at equal coverage and a lower NLL or CRPS", "-",
          lambda g: (lambda d: f"2-std width {d['scores']['test'][d['chosen']]['width_2sigma_mean_m']:.3f} vs "
                               f"{d['common_width_at_chosen_coverage_m']['test']:.3f} m, CRPS "
                               f"{d['scores']['test'][d['chosen']]['crps_m']:.4f} vs {d['scores']['test']['common']['crps_m']:.4f} m, "
                               f"NLL {d['scores']['test'][d['chosen']]['nll']:.3f} vs {d['scores']['test']['common']['nll']:.3f}")(
                                   g("fig09_layer_errors_calibrated")),
          lambda g: _all(g, "fig09_layer_errors_calibrated", (
              "ours: calibrated 2-std interval narrower than the common std's at equal coverage",
              "ours: calibrated std has a lower NLL or CRPS than the common std")), "fig09_layer_errors"),
    Claim("(beyond the paper)", "fusing Ours' points with calibrated point variances (fitted on another region) "
          "lowers the map's depth error on the test region, and on its relief", "-",
          lambda g: (lambda f: f"all cells {f['calibrated']['mean_abs_m']:.4f} vs spread {f['diffusion spread']['mean_abs_m']:.4f} / "
                               f"common {f['one common variance']['mean_abs_m']:.4f} m; relief "
                               f"{f['calibrated']['relief_mean_abs_m']:.4f} vs {f['diffusion spread']['relief_mean_abs_m']:.4f} / "
                               f"{f['one common variance']['relief_mean_abs_m']:.4f} m")(g("fig09_layer_errors_fusion")["fusion"]["test"]),
          lambda g: _all(g, "fig09_layer_errors_fusion", (
              "ours: fusing with calibrated point variances lowers the depth error on the UR test cells",
              "ours: fusing with calibrated point variances lowers the depth error on the UR test relief")),
          "fig09_layer_errors"),
    Claim("(beyond the paper)", "closed loop (sonar -> Ours -> map -> MPPI, unmapped tile): every run "
          "reaches the goal without a collision", "-",
          lambda g: ", ".join(f"{m} {s['n_reached']}/{s['n_runs']}" for m, s in g("closed_loop")["table"].items())
          + f"; Ours {g('closed_loop')['table']['ours']['period_ms_median']:.0f} ms per 1 s period",
          _v("closed_loop", "ours: every run reaches the goal without a collision"), "closed_loop"),
    Claim("(beyond the paper)", "closed loop: Ours' runs keep the planner's hard clearance (1 m) above the "
          "true seabed", "-",
          lambda g: ", ".join(f"{m} min {s['min_clearance_m']:.2f} m" for m, s in g("closed_loop")["table"].items()),
          _v("closed_loop", "ours: true clearance never below the hard clearance"), "closed_loop"),
    Claim("(beyond the paper)", "low terrain following over rough relief (3 m, 1,000 returns, 60 test missions): "
          "the mission set separates the maps (raw vs the oracle beyond the missions' spread)", "-",
          lambda g: (lambda n: ", ".join(f"{m} {s['violations']} viol / {s['collisions']} coll / {s['reached']} goals"
                                         for m, s in n["table"].items())
                     + f" of {n['table']['oracle']['n']}")(g("closed_loop_missions")),
          _v("closed_loop_missions", "the raw map differs from the oracle beyond the missions' spread "
             "(violations, min clearance or goals)"), "closed_loop_missions"),
    Claim("(beyond the paper)", "low terrain following: Ours never collides and has no more clearance violations "
          "than any other learned map at a path no longer than theirs", "-",
          lambda g: ", ".join(f"{m} {s['violations']} viol, {s['length_m']:.1f} m"
                              for m, s in g("closed_loop_missions")["table"].items() if m != "oracle"),
          lambda g: _all(g, "closed_loop_missions", (
              "ours: no collision",
              "ours: no more clearance violations than any other learned map, at a path no longer than theirs")),
          "closed_loop_missions"),
    Claim("(beyond the paper)", "low terrain following: Ours' loop fits the 1 s sonar period (median and p95)", "-",
          lambda g: (lambda s: f"Ours {s['period_ms_median']:.0f} / {s['period_ms_p95']:.0f} ms, GP "
                               f"{g('closed_loop_missions')['table']['gp']['period_ms_median']:.0f} ms")(
              g("closed_loop_missions")["table"]["ours"]),
          _v("closed_loop_missions", "ours: the loop fits the 1 s sonar period (median and p95)"), "closed_loop_missions"),
    Claim("(beyond the paper)", "the distilled sampler (1 network evaluation) scores within 1 % of the study "
          "sampler's CD (w = 4, 10 steps: 20 evaluations) on validation and test frames of both sets (4,000 returns; "
          "paired 90 % CI upper end)", "Sec. VIII names distillation; no number",
          lambda g: _distilled(g, ("val", "test"), "frames"),
          lambda g: _all(g, "distilled_sampler_claims", tuple(
              f"{fam}/{split}/frames: distilled within 1 % of the study sampler's CD (90 % CI upper end)"
              for fam in ("ur", "rm") for split in ("val", "test"))), "distilled_sampler"),
    Claim("(beyond the paper)", "the distilled sampler scores within 1 % of the study sampler's CD on sparse "
          "test frames of both sets (1,000 returns; paired 90 % CI upper end)", "-",
          lambda g: _distilled(g, ("test",), "sparse"),
          lambda g: _all(g, "distilled_sampler_claims", tuple(
              f"{fam}/test/sparse: distilled within 1 % of the study sampler's CD (90 % CI upper end)"
              for fam in ("ur", "rm"))), "distilled_sampler"),
    Claim("(beyond the paper)", "the distilled sampler takes <= 250 ms a frame on one core, and the loop with it "
          "(terrain update, MPPI at K = 2048) <= 400 ms",
          "sampler 847 ms (RTX 4090)",
          lambda g: (lambda c: f"sampler {c['distilled_ms']:.0f} ms, loop {c['distilled_loop_ms']:.0f} ms"
                     + (f" ({c['distilled_loop_2threads_ms']:.0f} ms on 2 threads)"
                        if "distilled_loop_2threads_ms" in c else ""))(g("tab4_runtime_claims")),
          lambda g: all(g("tab4_runtime_claims")["distilled_meets"].values()), "tab4_runtime"),
    Claim("Table IV", "the whole loop fits the 1 s sonar period", "encoder 5.3 + sampler 847 + map 34 + MPPI 42 ms",
          lambda g: f"{g('tab4_runtime_claims')['loop_ms']:.0f} ms per frame",
          lambda g: g("tab4_runtime_claims")["fits_1s"], "tab4_runtime"),
    *[c for name in ("URTerrain-like", "RMTerrain-like") for c in (
        _context_claim(name, ", 1,000 returns: with 4 past frames ours beats GP and single-frame LiDiff (CD with "
                       "paired 90 % CI below 0, and FS-0.5)", "gp_lidiff",
                       ("sparse: Ours beats GP in CD (90 % CI below 0) and FS",
                        "sparse: Ours beats single-frame LiDiff in CD (90 % CI below 0) and FS")),
        _context_claim(name, ", 1,000 returns: ours with past frames gets >= 80 % of the oracle's CD gain (LiDiff "
                       "fed the 4 past frames)", "oracle",
                       ("sparse: Ours gets >= 80 % of the oracle's CD gain over LiDiff (or beats it)",)),
        _context_claim(name, ", beam sectors missing from the current frame: ours with past frames beats "
                       "single-frame LiDiff in hole-region CD", "holes",
                       tuple(f"holes ({h}): Ours beats single-frame LiDiff in hole-region CD (90 % CI below 0)"
                             for h in ("sector", "edge"))),
        _context_claim(name, ": the past frames matter (frames from elsewhere or none raise ours' CD, 90 % CI "
                       "above 0)", "controls",
                       ("sparse: frames from elsewhere or none raise Ours' CD (90 % CI above 0)",)),
        _context_claim(name, ", the paper's density (4,000 returns): with 4 past frames ours beats single-frame "
                       "LiDiff and is no worse than the paper's Ours (paired 90 % CI)", "dense",
                       ("full frames: Ours is no worse than Ours (paper) (90 % CI upper end <= 0)",
                        "full frames: Ours beats single-frame LiDiff (90 % CI below 0)")))],
]
