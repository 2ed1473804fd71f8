"""Which selection criterion predicts a part's transfer success? (docs/generalization.md, "Part
selection"). A diagnostic over the candidates of a finished generalisation experiment:

    python -m graspdens.experiments.selection_diagnostic DIR --out diag.jsonl [--trials 150]
                                                          [--library-trials 100] [--no-refined] [--workers 2]

For every candidate part of every leave-one-out library of the experiment in ``DIR`` it records

* ``true``: the success rate of ``--trials`` grasps drawn from the density stage v would build
  from that part alone (:func:`~graspdens.learning.selection.executed_transfer` with stage v's
  seeds and execution kernels) and simulated on the *novel* object — the quantity a criterion
  should predict (a diagnostic only: no criterion sees it);
* every criterion of :mod:`graspdens.learning.selection`: the thesis' generality (from the
  experiment's part record), the refined generality, library trials (``--library-trials`` per
  library object), the visual fit on the novel object and the covered surface (``covered``),
  the rehearsal on the body rebuilt from the novel object's visual model (``rehearsed``:
  ``--trials`` grasps of the same density, drawn independently of ``true``'s), and the part's
  own grasps simulated on its source object (``own``);
* seconds and trial counts.

One JSON line per candidate, appended as soon as it is computed (a rerun skips the candidates
already in ``--out``). :func:`correlations` reads the file back and prints Spearman's ρ of every
criterion against ``true``, per novel object and pooled.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from ..density import load_density
from ..grasp.visual_body import body_from_visual_model
from ..learning.generality import Estimate
from ..learning.parts import LearnedObject, candidate_parts
from ..learning.selection import (executed_transfer, library_alignments, library_trials, refined_alignment_of,
                                  refined_generality, selection_value, visual_fit)
from .generalization import VISUAL_BODY, GeneralizationConfig, _derived, _key, _Simulate, _visual_model, execution_kernels

__all__ = ["CRITERIA", "correlations", "diagnose", "main"]

#: Columns of a diagnostic line that are criteria (larger should predict larger ``true``).
CRITERIA = ("generality", "refined", "trials", "fit", "trials_fit", "covered", "rehearsed", "own")


def diagnose(run_dir: str | Path, out: str | Path, *, trials: int = 150, library_trials_n: int = 100,
             workers: int = 2, objects: list[str] | None = None, progress: bool = True, refined: bool = True) -> Path:
    """Write the diagnostic lines of the experiment in ``run_dir`` to ``out`` (module docstring)."""
    root = Path(run_dir)
    cfg = json.loads((root / "config.json").read_text())
    # The stage-v kernels of this run (a directory made before execution_scale used the learned ones).
    run_cfg = GeneralizationConfig(objects=tuple(cfg["objects"]), execution_scale=cfg.get("execution_scale", 1.0),
                                   execution_bandwidths=cfg.get("execution_bandwidths"))
    names = list(cfg["objects"])
    seed, c = int(cfg["seed"]), float(cfg["c"])
    st, sr = cfg["comparison_bandwidths"]
    learned = {n: load_density(root / n / "learn" / "density.npz") for n in names}
    visual = {n: _visual_model(n, seed) for n in names}
    lib_all = {n: LearnedObject(n, visual[n], learned[n].with_bandwidths(position_bandwidth=st, orientation_bandwidth=sr))
               for n in names}
    out = Path(out)
    done = set()
    if out.exists():
        done = {(d["novel"], d["index"]) for d in map(json.loads, out.read_text().splitlines()) if d}
    simulate = _Simulate(workers)
    bodies = {n: _Simulate(workers, {VISUAL_BODY: partial(body_from_visual_model, visual[n])}) for n in names}
    for novel in objects or names:
        library = [lib_all[n] for n in names if n != novel]
        parts = candidate_parts(library, int(cfg["parts"]), seed=_derived(seed, _key(novel)))
        records = {}
        for f in root.glob(f"{novel}/parts-*/part-*.json"):
            rec = json.loads(f.read_text())
            records[rec["index"]] = rec
        for i, part in enumerate(parts):
            if (novel, i) in done:
                continue
            rec = records.get(i)
            if rec is None or rec["source"] != part.source or not np.allclose(rec["centre"], part.centre, atol=1e-12):
                raise ValueError(f"{root}: no part record {i} of {novel} matching the recomputed candidate")
            t0 = time.perf_counter()
            src = learned[part.source]
            exec_bw = execution_kernels(run_cfg, src)
            s5, s6 = _derived(seed, _key(novel), 5), _derived(seed, _key(novel), 6)
            al = refined_alignment_of(part, visual[novel], c=c, seed=s5)
            h = executed_transfer([al], visual[novel], bandwidths=exec_bw, c=c, seed=s5, settle_seed=s6)
            true = simulate(novel, h.sample(trials, seed=_derived(seed, _key(novel), 9, i)))
            # The experiment rehearses the draws of stream 9, the ones `true` runs on the object; a
            # fresh stream here keeps the two estimates' sampling errors independent.
            rehearsed = bodies[novel](VISUAL_BODY, h.sample(trials, seed=_derived(seed, _key(novel), 10, i)))
            fit = visual_fit(al, visual[novel])
            covered = selection_value({"visual_particles": len(part.visual), "selection": {"fit": {"coverage": fit.coverage}}},
                                      "covered")
            sel_seed = _derived(seed, _key(novel), 8, i)
            # The library criteria align the part on every library object (2 refined alignments, most
            # of a candidate's time); refined=False and library_trials_n=0 skip them (they read nan).
            als = library_alignments(part, library, c=c, seed=sel_seed) if refined or library_trials_n > 0 else None
            rg = (refined_generality(part, library, c=c, seed=sel_seed, alignments=als) if refined
                  else Estimate(float("nan"), float("nan"), 0))
            if library_trials_n > 0:
                lt = library_trials(part, library, simulate, bandwidths=exec_bw, n_trials=library_trials_n, c=c,
                                    seed=sel_seed, alignments=als)
                own = simulate(part.source, part.grasp.with_bandwidths(position_bandwidth=exec_bw[0],
                                                                       orientation_bandwidth=exec_bw[1])
                               .sample(library_trials_n, seed=_derived(sel_seed, 4))).mean()
                lt_trials = sum(o.trials for o in lt)
                lt_rate = sum(o.successes for o in lt) / lt_trials if lt_trials else 0.0
            else:  # library trials skipped (--library-trials 0): those criteria read nan
                lt, own, lt_rate = [], float("nan"), float("nan")
            line = {"novel": novel, "index": i, "source": part.source, "radius": part.radius, "span": part.span,
                    "true": float(true.mean()), "true_trials": trials,
                    "generality": rec["generality"], "refined": rg.value, "refined_stderr": rg.stderr,
                    "trials": lt_rate, "library_trials": {o.name: [o.trials, o.successes] for o in lt},
                    "fit": fit.coverage, "fit_best": fit.best_coverage, "fit_residual": fit.residual,
                    "trials_fit": lt_rate * fit.coverage, "covered": covered,
                    "rehearsed": float(rehearsed.mean()), "own": float(own),
                    "ess_novel": al.ess, "seconds": round(time.perf_counter() - t0, 1)}
            with out.open("a") as fh:
                fh.write(json.dumps(line) + "\n")
            if progress:
                print(f"[selection diagnostic] {novel} {i} ({part.source}, r {part.radius * 1e3:.0f} mm): "
                      f"true {line['true']:.2f} | m {line['generality']:.3f} refined {rg.value:.3f} "
                      f"trials {lt_rate:.2f} fit {fit.coverage:.2f} rehearsed {line['rehearsed']:.2f} own {line['own']:.2f} "
                      f"({line['seconds']} s)", file=sys.stderr, flush=True)
    return out


def correlations(path: str | Path) -> dict:
    """Spearman's ρ (and p) of each criterion against ``true``, per novel object and pooled, and
    the true success of the part each criterion would select (its top-ranked candidate)."""
    from scipy.stats import spearmanr

    lines = [json.loads(s) for s in Path(path).read_text().splitlines() if s.strip()]
    groups = {n: [d for d in lines if d["novel"] == n] for n in dict.fromkeys(d["novel"] for d in lines)}
    result = {}
    for name, rows in [*groups.items(), ("pooled", lines)]:
        true = np.array([d["true"] for d in rows])
        entry = {"n": len(rows), "best_true": float(true.max()), "mean_true": float(true.mean())}
        for crit in CRITERIA:
            v = np.array([d[crit] for d in rows], dtype=float)
            ok = np.isfinite(v)  # criteria skipped for some candidates (nan) are compared on the others
            rho, p = (spearmanr(v[ok], true[ok]) if ok.sum() > 2 and np.ptp(v[ok]) > 0 and np.ptp(true[ok]) > 0
                      else (np.nan, np.nan))
            entry[crit] = {"rho": float(rho), "p": float(p), "n": int(ok.sum())}
            if name != "pooled" and ok.any():
                entry[crit]["selected_true"] = float(true[ok][int(np.argmax(v[ok]))])
        result[name] = entry
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m graspdens.experiments.selection_diagnostic", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--out", required=True)
    ap.add_argument("--trials", type=int, default=150)
    ap.add_argument("--library-trials", type=int, default=100,
                    help="library trials per part and object (0: skip the trials criteria)")
    ap.add_argument("--no-refined", action="store_true", help="skip the refined generality (reads nan)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--objects", nargs="+")
    ap.add_argument("--report", action="store_true", help="only print the correlations of --out")
    a = ap.parse_args(argv)
    if not a.report:
        diagnose(a.run_dir, a.out, trials=a.trials, library_trials_n=a.library_trials, workers=a.workers,
                 objects=a.objects, refined=not a.no_refined)
    print(json.dumps(correlations(a.out), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
