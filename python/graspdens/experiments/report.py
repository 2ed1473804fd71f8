"""``DIR/report.md`` of the generalisation experiment: Tables 5.1–5.3 beside the thesis' numbers,
the selected parts, and the figures (:mod:`.figures`)."""
from __future__ import annotations

import math

from .._atomic import atomic_write_text

__all__ = ["THESIS_VISION", "THESIS_GENERALIZATION", "write_report", "report_text"]

#: Table 5.1 of the thesis: (successes, grasps) from the vision-based initial densities (GraspIt!).
THESIS_VISION = {"goblet": (9236, 157282), "mug": (15119, 119913), "teapot": (11453, 136415),
                 "wine_glass": (8096, 126254)}
#: Table 5.2: (successes, grasps) from the generalisation-based initial densities.
THESIS_GENERALIZATION = {"goblet": (4948, 23645), "mug": (5756, 15191), "teapot": (4715, 17712),
                         "wine_glass": (3265, 18267)}


#: How each stage-iv criterion (GeneralizationConfig.selection) is described in the report.
_SELECTION_TEXT = {
    "generality": "generality, Eq. 5.6 (the thesis')",
    "refined": "Eq. 5.6 on the executed (refined, settled) transfer (beyond the thesis)",
    "trials": "success of the executed transfer simulated on the library objects (beyond the thesis)",
    "fit": "visual coverage of the novel object by the part at its refined poses (beyond the thesis)",
    "trials_fit": "library trials' success × visual coverage of the novel object (beyond the thesis)",
    "covered": "visual coverage of the novel object by the part at its refined poses × √(its visual "
               "particles): the covered surface (beyond the thesis)",
    "rehearsed": "success of the executed transfer simulated on a body rebuilt from the novel object's visual "
                 "model: the robot rehearsing the part's grasps on what it sees (beyond the thesis)",
}


def _pct(x: float) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"


def _count_table(title: str, results: dict, key: str, thesis: dict) -> list[str]:
    lines = [f"### {title}", "",
             "| object | successes | grasps | rate ± s.e. | thesis successes | thesis grasps | thesis rate |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, o in results["objects"].items():
        r = o[key]
        ts, tn = thesis.get(name, (None, None))
        thesis_cols = f"{ts} | {tn} | {_pct(ts / tn)}" if ts else "– | – | –"
        lines.append(f"| {name} | {r['successes']} | {r['trials']} | {_pct(r['rate'])} ± {_pct(r['stderr'])} "
                     f"| {thesis_cols} |")
    return lines + [""]


def _ratio(a: float, b: float) -> str:
    return f"{b / a:.1f}×" if a > 0 else "∞"


def report_text(result) -> str:
    """The report's Markdown for a :class:`~.generalization.GeneralizationResult`."""
    res, cfg = result.results, result.config
    st, sr = cfg.comparison_bandwidths
    lines = ["# Generalisation across objects (thesis Section 5.4.2)", "",
             "Reproduces the thesis' Tables 5.1–5.3 and Figures 5.3, 5.9–5.11 (`graspdens experiment "
             "generalization`; method in docs/generalization.md).", "",
             "## Configuration", "",
             f"- objects: {', '.join(cfg.objects)}; seed {cfg.seed}",
             (f"- each exploration: {cfg.trials} trials in {cfg.rounds} rounds (round 0 — the trials drawn "
              f"from the initial density, compared below — holds {cfg.trials // cfg.rounds}), then "
              if cfg.rounds > 1 else
              f"- each exploration: one batch of {cfg.trials} trials drawn from the initial density (the "
              f"thesis' protocol; compared below), then ")
             + f"{cfg.evaluation} evaluation trials of the learned density",
             f"- leave-one-out: {cfg.parts} candidate parts per library of {len(cfg.objects) - 1} objects "
             f"(thesis: 100), best k = {cfg.k}, c = {cfg.c:g}",
             f"- comparison bandwidths (learned densities in Eq. 5.5): σ_t = {st * 1e3:g} mm, σ_r = {sr:g} rad",
             "- execution bandwidths (generalisation-based initial density): "
             + (f"σ_t = {cfg.execution_bandwidths[0] * 1e3:g} mm, σ_r = {cfg.execution_bandwidths[1]:g} rad"
                if cfg.execution_bandwidths else "the learned kernels of the selected part's source object"
                + ("" if cfg.execution_scale == 1 else f" × {cfg.execution_scale:g}")),
             f"- estimator options: {dict(cfg.score_options) or 'defaults'}",
             "- stage v transfer (`--transfer`): "
             + ("refined (beyond the thesis: upright ICP refinement of the part's alignment, fine-kernel "
                "weights, grasps settled along their approach)" if cfg.transfer == "refined"
                else "the thesis' Eq. 5.4 as written"),
             "- stage iv part selection (`--selection`): "
             + _SELECTION_TEXT.get(cfg.selection, cfg.selection)
             + (f", {cfg.selection_trials} library trials per part and library object"
                if "trials" in cfg.selection else ""),
             "- transferred grasps turned onto the novel object's normals (`--snap`, beyond the thesis): "
             + ("yes" if cfg.snap else "no"),
             f"- compute: {res['seconds']:.0f} s over all stages ({res['wall_seconds']:.0f} s in the last invocation)",
             "", "## Success rates of the initial densities", ""]
    lines += _count_table("Table 5.1 — vision-based initial densities", res, "vision", THESIS_VISION)
    lines += _count_table("Table 5.2 — generalisation-based initial densities", res, "generalization",
                          THESIS_GENERALIZATION)
    lines += ["### Table 5.3 — success rates side by side", "",
              "| object | vision | generalisation | ratio | thesis vision | thesis generalisation | thesis ratio |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    ours_v, ours_g = [], []
    for name, o in res["objects"].items():
        v, g = o["vision"]["rate"], o["generalization"]["rate"]
        ours_v.append(v)
        ours_g.append(g)
        tv = THESIS_VISION.get(name)
        tg = THESIS_GENERALIZATION.get(name)
        thesis = (f"{_pct(tv[0] / tv[1])} | {_pct(tg[0] / tg[1])} | {_ratio(tv[0] / tv[1], tg[0] / tg[1])}"
                  if tv and tg else "– | – | –")
        lines.append(f"| {name} | {_pct(v)} | {_pct(g)} | {_ratio(v, g)} | {thesis} |")
    mv, mg = sum(ours_v) / len(ours_v), sum(ours_g) / len(ours_g)
    known = [n for n in res["objects"] if n in THESIS_VISION]
    if known:
        tv = sum(THESIS_VISION[n][0] / THESIS_VISION[n][1] for n in known) / len(known)
        tg = sum(THESIS_GENERALIZATION[n][0] / THESIS_GENERALIZATION[n][1] for n in known) / len(known)
        thesis = f"{_pct(tv)} | {_pct(tg)} | {_ratio(tv, tg)}"
    else:
        thesis = "– | – | –"
    lines += [f"| mean | {_pct(mv)} | {_pct(mg)} | {_ratio(mv, mg)} | {thesis} |", ""]

    lines += ["## Learning after exploration", "",
              "Whole explorations (all rounds) and the learned densities' evaluation trials.", "",
              "| object | initial | rounds' success rates | learned density |", "|---|---|---|---:|"]
    for name, o in res["objects"].items():
        for key in ("vision", "generalization"):
            e = o[key]["exploration"]
            learned = _pct(e["learned"]["rate"]) if e["learned"] else "–"
            lines.append(f"| {name} | {key} | {' → '.join(_pct(x) for x in e['rounds'])} | {learned} |")
    lines += ["", "## Selected parts (Figures 5.9, 5.10)", "",
              f"The best part under the selection criterion ({cfg.selection}) of each leave-one-out library "
              "(centre and radius in the source object's frame; span = largest distance between its "
              "particles); simulated trials = the stage's trials on the library objects / on the body rebuilt from "
              "the novel object's visual model (neither touches the novel object).", "",
              "| novel object | source | centre (mm) | radius (mm) | span (mm) | generality ± s.e. | f per object "
              "| selection score | simulated trials (library / visual body) |",
              "|---|---|---|---:|---:|---:|---|---:|---:|"]
    from ..learning.selection import selection_value

    for name, o in res["objects"].items():
        p = o["part"]
        centre = ", ".join(f"{1e3 * v:.0f}" for v in p["centre"])
        per = "; ".join(f"{n} {s['f']:.3f}" for n, s in p["per_object"].items())
        sel = o.get("selection", {})
        lines.append(f"| {name} | {p['source']} | ({centre}) | {1e3 * p['radius']:.0f} | {1e3 * p['span']:.0f} "
                     f"| {p['generality']:.3f} ± {p['stderr']:.3f} | {per} "
                     f"| {selection_value(p, cfg.selection):.3f} | {sel.get('library_trials', 0)} / {sel.get('rehearsal_trials', 0)} |")
    figs = result.figures
    if figs:
        lines += ["", "## Figures", ""]
        captions = {"generality_vs_size": "Figure 5.3 — generality of every candidate part against its size",
                    "selected_parts": "Figures 5.9–5.10 — the selected parts: source object (grey), the part's "
                                      "visual points (red), ten of its grasps (blue hands) and many grasp "
                                      "positions (blue dots)",
                    "transferred": "Figure 5.11 — ten grasps drawn from each novel object's "
                                   "generalisation-based initial density"}
        for key, path in figs.items():
            lines += [f"![{captions.get(key, key)}]({path})", "", f"*{captions.get(key, key)}.*", ""]
    return "\n".join(lines) + "\n"


def write_report(result, *, figures: bool = True) -> None:
    """Write ``report.md`` and (with ``figures``) its figures into ``result.out``."""
    from .figures import write_figures

    result.figures = {}
    if figures:
        try:
            result.figures = write_figures(result)
        except ImportError:  # matplotlib missing: the tables alone
            pass
    atomic_write_text(result.out / "report.md", report_text(result))
