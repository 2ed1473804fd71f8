"""The generalisation experiment end to end (Section 5.4.2), tiny: three objects, 200 trials per
exploration in one round, two candidate parts per library, small estimator samples (≈ 30 s).

The properties: every number of results.json is what the stage outputs say (trial files, part
files), the stored initial densities are the documented ones, the selected part is the best
scored one, a rerun does no work and changes nothing, lost outputs are recomputed identically,
and another configuration is refused."""
from __future__ import annotations

import argparse
import json
import math
import shutil

import numpy as np
import pytest

import graspdens as gd
from graspdens.experiments import GeneralizationConfig, run_generalization
from graspdens.experiments import generalization as gen_mod
from graspdens.experiments.generalization import EXECUTION_SCALE
from graspdens.learning import RunConfigError, load_trials, object_initial_density

OBJECTS = ("mug", "goblet", "wine_glass")
# selection="generality": the thesis' stage iv (the default, "fit", is tested on this run's
# libraries by test_selection_stage_..., at small alignment sizes).
TINY = dict(objects=OBJECTS, trials=200, rounds=1, evaluation=0, parts=2, seed=3, selection="generality",
            score_options=dict(n_proposals=200, n_refine=100, n_correlation=50, n_particles=300, n_samples=300))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment") / "gx"
    return run_generalization(out, workers=2, progress=False, **TINY)


def _results(out):
    r = json.loads((out / "results.json").read_text())
    r.pop("wall_seconds")
    return r


def test_results_match_the_stage_outputs(tiny_run):
    out = tiny_run.out
    res = json.loads((out / "results.json").read_text())
    assert set(res["objects"]) == set(OBJECTS)
    assert res["comparison_bandwidths"] == {"position_bandwidth": 0.01, "orientation_bandwidth": 0.3}
    for name, o in res["objects"].items():
        for key, run_dir in (("vision", "learn"), ("generalization", "generalization")):
            t = load_trials(out / name / run_dir)
            first = t.round == 0
            assert o[key]["trials"] == int(first.sum()) == TINY["trials"]
            assert o[key]["successes"] == int(t.success[first].sum())
            p = o[key]["successes"] / TINY["trials"]
            assert o[key]["rate"] == pytest.approx(p)
            assert o[key]["stderr"] == pytest.approx(np.sqrt(p * (1 - p) / TINY["trials"]))
        part = o["part"]
        assert part["source"] in OBJECTS and part["source"] != name
        # Eq. 5.6: the mean of f over the training objects other than the part's source.
        others = set(OBJECTS) - {name, part["source"]}
        assert set(part["per_object"]) == others
        assert part["generality"] == pytest.approx(np.mean([s["f"] for s in part["per_object"].values()]))
        files = sorted((out / name).glob("parts-*/part-*.json"))
        assert len(files) == TINY["parts"]
        best = max(json.loads(f.read_text())["generality"] for f in files)
        assert part["generality"] == best
        assert part["candidates"] == TINY["parts"]


def test_initial_densities_are_the_documented_ones(tiny_run):
    out = tiny_run.out
    for name in OBJECTS:
        vision = gd.load_density(out / name / "vision_initial.npz")
        ref = object_initial_density(name, seed=TINY["seed"])
        np.testing.assert_array_equal(vision.particles, ref.particles)
        g = gd.load_density(out / name / "generalization_initial.npz")
        assert isinstance(g, gd.SE3Density) and len(g) == 2000
        np.testing.assert_allclose(np.linalg.norm(g.orientations, axis=1), 1.0, atol=1e-9)
        # Execution kernels: the learned kernels of the selected part's source object, scaled.
        source = json.loads((out / "results.json").read_text())["objects"][name]["part"]["source"]
        learned = gd.load_density(out / source / "learn" / "density.npz")
        assert (g.position_bandwidth, g.orientation_bandwidth) == pytest.approx(
            (EXECUTION_SCALE * learned.position_bandwidth, EXECUTION_SCALE * learned.orientation_bandwidth), rel=1e-12)
        # The transferred grasps are on the novel object: palms within a hand's reach of its surface.
        model = tiny_run.runs[name].visual.positions
        d = np.min(np.linalg.norm(g.positions[:200, None, :] - model[None, ::4, :], axis=2), axis=1)
        assert np.median(d) < 0.05


def test_report_has_the_tables_and_figures(tiny_run):
    text = (tiny_run.out / "report.md").read_text()
    for needle in ("Table 5.1", "Table 5.2", "Table 5.3", "37.9 %", "σ_t = 10 mm, σ_r = 0.3 rad"):
        assert needle in text
    # One round is the thesis' single batch, and the report says so (not "in 1 rounds").
    assert f"one batch of {TINY['trials']} trials drawn from the initial density" in text
    for rel in tiny_run.figures.values():
        assert (tiny_run.out / rel).stat().st_size > 1000
        assert rel in text


def test_rerun_does_no_work_and_changes_nothing(tiny_run, monkeypatch, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_run.out, out)
    before = _results(out)

    def forbidden(*a, **k):
        raise AssertionError("a finished stage ran again")

    for name in ("learn", "generality", "executed_transfer", "object_initial_density"):
        monkeypatch.setattr(gen_mod, name, forbidden)
    run_generalization(out, workers=2, progress=False, figures=False, **TINY)
    after = _results(out)
    assert after.pop("out") == str(out) and before.pop("out") == str(tiny_run.out)
    assert after == before


def test_lost_outputs_are_recomputed_identically(tiny_run, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_run.out, out)
    before = _results(tiny_run.out)
    (out / "results.json").unlink()
    next((out / "mug").glob("parts-*/part-0001.json")).unlink()
    (out / "goblet" / "generalization_initial.npz").unlink()
    res = run_generalization(out, workers=2, progress=False, figures=False, **TINY)
    after = _results(out)
    # The recomputed part's timing differs; every score and count is bit-identical.
    for r in (before, after):
        r.pop("seconds"), r.pop("out")
        for o in r["objects"].values():
            o["part"].pop("seconds")
    assert after == before
    np.testing.assert_array_equal(gd.load_density(out / "goblet" / "generalization_initial.npz").particles,
                                  res.runs["goblet"].generalization_initial.particles)


def test_another_configuration_is_refused(tiny_run):
    with pytest.raises(RunConfigError, match="parts"):
        run_generalization(tiny_run.out, progress=False, **{**TINY, "parts": 3})
    # Initial densities of the thesis' transfer and of the refined one are never mixed.
    with pytest.raises(RunConfigError, match="transfer"):
        run_generalization(tiny_run.out, progress=False, **{**TINY, "transfer": "thesis"})
    with pytest.raises(RunConfigError, match="execution_scale"):
        run_generalization(tiny_run.out, progress=False, **{**TINY, "execution_scale": 0.5})


def test_a_directory_from_before_the_execution_scale_reads_as_the_learned_kernels(tiny_run, tmp_path):
    # Its config.json has no execution_scale: it was made with the source's kernels as learned
    # (scale 1), so today's default is refused by name and --execution-scale 1 is accepted.
    out = tmp_path / "old"
    shutil.copytree(tiny_run.out, out)
    cfg = json.loads((out / "config.json").read_text())
    del cfg["execution_scale"]
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(RunConfigError, match="execution_scale"):
        run_generalization(out, progress=False, figures=False, **TINY)
    gen_mod._bind(out, GeneralizationConfig(**{**TINY, "execution_scale": 1.0}))


def test_refined_transfer_puts_the_palms_at_the_standoff(tiny_run):
    # Stage v settles every transferred grasp: its palm is 1–4 mm from the first point of the
    # novel object's visual model in its footprint, unless that needs a move beyond max_travel
    # (or nothing is in the footprint), and then the grasp is where the alignment put it.
    from graspdens.conventions import matrix_from_quat
    from graspdens.grasp.hand import BARRETT
    from graspdens.learning.settle import DEFAULT_MAX_TRAVEL

    assert tiny_run.config.transfer == "refined"
    for name in OBJECTS:
        g = tiny_run.runs[name].generalization_initial.particles[:300]
        pts = tiny_run.runs[name].visual.positions
        z = matrix_from_quat(g[:, 3:])[:, :, 2]
        for x, zi in zip(g, z):
            d = pts - x[:3]
            ax = d @ zi
            lat = np.linalg.norm(d - ax[:, None] * zi, axis=1)
            m = (lat <= BARRETT.palm_radius) & (ax >= -BARRETT.palm_depth)
            if not m.any():
                continue
            gap = ax[m].min()
            settled = 0.001 - 1e-9 <= gap <= 0.004 + 1e-9
            # Left unmoved only if some stand-off s in [1, 4] mm would have needed |gap − s| > max_travel.
            assert settled or gap - 0.001 > DEFAULT_MAX_TRAVEL or gap - 0.004 < -DEFAULT_MAX_TRAVEL, gap


@pytest.mark.parametrize("bad, match", [
    (dict(objects=("mug", "goblet")), "at least 3"),
    (dict(objects=("mug", "mug", "goblet")), "distinct"),
    (dict(trials=0), "trials"),
    (dict(trials=5, rounds=6), "rounds"),
    (dict(parts=1, k=2), "k"),
    (dict(c=0.5), "c must"),
    (dict(comparison_bandwidths=(float("nan"), 0.3)), "comparison_bandwidths"),
    (dict(execution_bandwidths=(0.001, 4.0)), "execution_bandwidths"),
    (dict(execution_scale=0.0), "execution_scale"),
    (dict(execution_scale=1.5), "execution_scale"),
    (dict(execution_scale=float("nan")), "execution_scale"),
    (dict(execution_scale=True), "execution_scale"),
    (dict(seed=-1), "seed"),
    (dict(snap="yes"), "snap"),
    (dict(transfer="icp"), "transfer must be one of thesis, refined"),
    (dict(selection="oracle"), "selection must be one of generality"),
    (dict(selection_trials=0), "selection_trials"),
    (dict(transfer_options={"top": 3}), "transfer_options"),
])
def test_bad_configuration_is_rejected(bad, match):
    with pytest.raises((ValueError, TypeError), match=match):
        GeneralizationConfig(**bad)


def test_unknown_object_fails_before_any_work(tmp_path):
    with pytest.raises((ValueError, FileNotFoundError)):
        run_generalization(tmp_path / "x", objects=("mug", "goblet", "no_such_object"), progress=False)
    assert not (tmp_path / "x" / "mug").exists()


def test_command_line(tmp_path, capsys):
    from graspdens.experiments.cli import add_parser

    ap = argparse.ArgumentParser(prog="graspdens")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["experiment", "generalization", "--out", str(tmp_path / "x"), "--parts", "7",
                          "--trials", "900", "--objects", "mug", "goblet"])
    assert (args.parts, args.trials, args.rounds, args.seed) == (7, 900, gen_mod.DEFAULT_ROUNDS, 0)
    assert (args.selection, args.selection_trials, args.k, args.execution_scale) == ("rehearsed", 100, 1, EXECUTION_SCALE)
    assert GeneralizationConfig().selection == "rehearsed"
    assert args.func(args) == 2  # two objects: a precise error, no traceback
    assert "at least 3" in capsys.readouterr().err


def _stage_iv(tiny_run, tmp_path, novel: str, **overrides):
    """Stage iv of the tiny run's leave-``novel``-out library, in a copy of its directory, with
    TINY's configuration, small alignments and ``overrides``: ``run() → (stage, part records)``,
    each call on fresh copies of the part records."""
    from graspdens.learning.parts import LearnedObject

    out = tmp_path / "copy"
    shutil.copytree(tiny_run.out, out)
    fast = {"align": dict(n_proposals=150, n_refine=60, refine_rounds=1, n_correlation=50),
            "refine": dict(top=8, n_correlation=50)}
    cfg = GeneralizationConfig(**{**TINY, "transfer_options": fast, **overrides})
    runs = tiny_run.runs
    library = [LearnedObject(n, runs[n].visual, runs[n].learned.with_bandwidths(position_bandwidth=0.01,
                                                                               orientation_bandwidth=0.3))
               for n in OBJECTS if n != novel]
    kernels = {o.name: (runs[o.name].learned.position_bandwidth, runs[o.name].learned.orientation_bandwidth)
               for o in library}

    def run():
        scores = [dict(s) for s in runs[novel].scores]
        stage = gen_mod._select(cfg, out, novel, library, runs[novel].candidates, scores, runs[novel].visual,
                                kernels, 2, False)
        return stage, scores

    return run


def test_selection_stage_scores_every_candidate_counts_its_trials_and_caches(tiny_run, tmp_path, monkeypatch):
    # Stage iv with selection = trials_fit on the tiny run's libraries: every candidate gets the
    # library trials (selection_trials per library object other than its source) and a visual
    # fit; the best under the criterion is chosen; a rerun reads the cached scores back.
    novel = "mug"
    stage_iv = _stage_iv(tiny_run, tmp_path, novel, selection="trials_fit", selection_trials=8)
    stage, scores = stage_iv()
    runs = tiny_run.runs
    assert stage["criterion"] == "trials_fit"
    assert stage["library_trials"] == 8 * len(scores)  # three objects: one library object per part
    for part, rec in zip(runs[novel].candidates, scores):
        lt = rec["selection"]["library_trials"]
        assert set(lt) == set(OBJECTS) - {novel, part.source}
        assert all(o["trials"] == 8 and 0 <= o["successes"] <= 8 for o in lt.values())
        assert 0.0 <= rec["selection"]["fit"]["coverage"] <= 1.0
    values = [gen_mod.selection_value(r, "trials_fit") for r in scores]
    assert gen_mod._selected(scores, 1, "trials_fit") == [int(np.argmax(values))]

    def forbidden(*a, **k):
        raise AssertionError("a cached selection score was recomputed")

    monkeypatch.setattr(gen_mod, "library_trials", forbidden)
    monkeypatch.setattr(gen_mod, "visual_fit", forbidden)
    assert [r["selection"] for r in stage_iv()[1]] == [r["selection"] for r in scores]


def test_rehearsed_selection_simulates_each_candidate_on_the_visual_body_and_caches(tiny_run, tmp_path, monkeypatch):
    # Stage iv with selection = rehearsed: every candidate's executed transfer onto the novel
    # object's visual model is simulated selection_trials times on the body rebuilt from that
    # model (no library trial, no trial on the novel object); the best rate is chosen; a rerun
    # reads the cached scores back.
    stage_iv = _stage_iv(tiny_run, tmp_path, "goblet", selection="rehearsed", selection_trials=12)
    stage, scores = stage_iv()
    assert (stage["criterion"], stage["library_trials"]) == ("rehearsed", 0)
    assert stage["rehearsal_trials"] == 12 * len(scores)
    for rec in scores:
        r = rec["selection"]["rehearsal"]
        assert r["trials"] == 12 and 0 <= r["successes"] <= 12
    values = [gen_mod.selection_value(r, "rehearsed") for r in scores]
    assert gen_mod._selected(scores, 1, "rehearsed") == sorted(range(len(values)), key=lambda i: (-values[i], i))[:1]

    def forbidden(*a, **k):
        raise AssertionError("a cached selection score was recomputed")

    monkeypatch.setattr(gen_mod, "visual_rehearsal", forbidden)
    assert [r["selection"] for r in stage_iv()[1]] == [r["selection"] for r in scores]


def test_selection_diagnostic_records_every_criterion_and_resumes(tiny_run, tmp_path):
    # The diagnostic of a finished run: one line per candidate with the true transfer success and
    # every criterion; a rerun appends nothing; the correlations read the file back.
    from graspdens.experiments.selection_diagnostic import CRITERIA, correlations, diagnose
    from graspdens.learning.selection import FIT_MIN_POINTS

    out = tmp_path / "diag.jsonl"
    diagnose(tiny_run.out, out, trials=10, library_trials_n=0, workers=2, objects=["mug"], progress=False,
             refined=False)
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    assert [d["index"] for d in lines] == list(range(TINY["parts"]))
    for d in lines:
        assert set(CRITERIA) <= set(d) and d["novel"] == "mug" and d["true_trials"] == 10
        assert 0.0 <= d["true"] <= 1.0 and 0.0 <= d["rehearsed"] <= 1.0
        assert math.isnan(d["refined"]) and math.isnan(d["trials"])  # skipped criteria read nan
        n_visual = len(tiny_run.runs["mug"].candidates[d["index"]].visual)
        assert d["covered"] == pytest.approx(d["fit"] * math.sqrt(n_visual) if n_visual >= FIT_MIN_POINTS else 0.0)
    diagnose(tiny_run.out, out, trials=10, library_trials_n=0, workers=2, objects=["mug"], progress=False,
             refined=False)
    assert len(out.read_text().splitlines()) == len(lines)
    corr = correlations(out)
    assert corr["mug"]["n"] == len(lines) and set(CRITERIA) <= set(corr["pooled"])


def _plane_model(n=400, seed=0):
    """Visual model of the plane z = 0 (outward normal +z), 10 cm square."""
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)]
    return gd.R3S2Density(np.c_[pts, np.tile([0.0, 0.0, 1.0], (n, 1))], position_bandwidth=0.003,
                          orientation_bandwidth=0.3)


def test_snap_turns_the_approach_onto_the_normal_by_the_smallest_rotation():
    from scipy.spatial.transform import Rotation

    from graspdens.conventions import matrix_from_quat, quat_from_matrix
    from graspdens.experiments.snap import snap_to_surface

    rng = np.random.default_rng(1)
    down = Rotation.from_euler("x", np.pi)  # approach +z of the hand → −z of the object
    tilt = Rotation.from_rotvec(rng.normal(size=(50, 3)) * 0.3)
    rot = (tilt * down * Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, (50, 1)))).as_matrix()
    grasps = np.c_[rng.uniform(-0.03, 0.03, (50, 2)), rng.uniform(0.0, 0.01, 50), quat_from_matrix(rot)]
    out = snap_to_surface(grasps, _plane_model())
    new = matrix_from_quat(out[:, 3:])
    np.testing.assert_allclose(new[:, :, 2], np.tile([0.0, 0.0, -1.0], (50, 1)), atol=1e-9)
    # Palm at the grasp's own height clipped to the 1–4 mm stand-off, above the nearest particle.
    np.testing.assert_allclose(out[:, 2], np.clip(grasps[:, 2], 0.001, 0.004), atol=1e-12)
    assert np.max(np.linalg.norm(out[:, :2] - grasps[:, :2], axis=1)) < 0.01
    # Smallest rotation: its axis is perpendicular to the old approach, its angle the tilt.
    delta = Rotation.from_matrix(new @ np.transpose(rot, (0, 2, 1))).as_rotvec()
    old_z = rot[:, :, 2]
    angle = np.arccos(np.clip(-old_z[:, 2], -1, 1))
    np.testing.assert_allclose(np.linalg.norm(delta, axis=1), angle, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", delta, old_z), 0.0, atol=1e-9)


def test_snap_keeps_a_flush_grasp_and_rejects_bad_input():
    from graspdens.experiments.snap import snap_to_surface, snapped_density

    model = _plane_model()
    flush = np.array([[0.01, 0.0, 0.002, 0.0, 1.0, 0.0, 0.0]])  # 180° about x: approach −z
    out = snap_to_surface(flush, model)
    np.testing.assert_allclose(out[0, 2:], flush[0, 2:], atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        snap_to_surface(np.zeros((3, 6)), model)
    with pytest.raises(ValueError):
        snap_to_surface([[0, 0, 0, 2.0, 0, 0, 0]], model)
    with pytest.raises(TypeError):
        snapped_density(model, model)
    d = snapped_density(gd.SE3Density(np.repeat(flush, 3, axis=0), position_bandwidth=0.001,
                                      orientation_bandwidth=0.01), model)
    assert (len(d), d.position_bandwidth, d.orientation_bandwidth) == (3, 0.001, 0.01)
