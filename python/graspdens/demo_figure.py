"""The demo's figure: what learning by exploration did, panel by panel.

Top: success rate per round against trials, grasps of the initial density around the object,
grasps of the learned density (thesis Figures 1.1a and 5.7: approach axes, green = success).
Bottom: the bandwidths chosen each round, the outcome of every round by reason, and the robot
scenario's grasps (estimated vs true pose).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .conventions import matrix_from_quat

__all__ = ["learning_figure"]

_REASON_COLOURS = {"success": "seagreen", "not force-closure": "goldenrod", "initial collision": "indianred",
                   "no contact": "slategray", "unreachable": "plum", "no feasible grasp": "black"}


def learning_figure(path: Path, res, initial, attempts, obj_name: str, where: str = "") -> None:
    """The figure of the module doc; ``where`` qualifies the title (e.g. ``"on a table"``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .grasp import load_object

    obj = load_object(obj_name)
    fig = plt.figure(figsize=(16, 9.5))
    _curve(fig.add_subplot(2, 3, 1), res)
    t = res.trials
    learning = [r for r in res.rounds if not r.evaluation]
    first = t.round == 0
    last = t.round == (res.evaluation.round if res.evaluation else learning[-1].round)
    _grasps(fig.add_subplot(2, 3, 2, projection="3d"), obj, t.pose[first], t.success[first],
            f"initial density ({len(initial)} particles): {t.success[first].mean():.1%} succeed")
    _grasps(fig.add_subplot(2, 3, 3, projection="3d"), obj, t.pose[last], t.success[last],
            f"learned density ({len(res.density) if res.density is not None else 0} particles): "
            f"{t.success[last].mean():.1%} succeed")
    _bandwidths(fig.add_subplot(2, 3, 4), learning)
    _reasons(fig.add_subplot(2, 3, 5), res)
    _robot(fig.add_subplot(2, 3, 6), attempts)
    fig.suptitle(f"graspdens: learning to grasp the {obj_name}{' ' + where if where else ''} by exploration "
                 f"(MuJoCo, Barrett hand, "
                 f"Ferrari–Canny ε > 0.05)", fontsize=13)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def _curve(ax, res) -> None:
    learning = [r for r in res.rounds if not r.evaluation]
    ends = np.cumsum([r.trials for r in learning])
    rates = [100 * r.success_rate for r in learning]
    ax.step(np.concatenate([[0], ends]), [rates[0]] + rates, where="pre", color="steelblue", lw=2,
            label="round's success rate")
    ax.plot(ends - np.array([r.trials for r in learning]) / 2, rates, "o", color="steelblue")
    ev = res.evaluation
    if ev is not None:
        ax.plot([ends[-1]], [100 * ev.success_rate], "D", color="seagreen", ms=9,
                label=f"final density: {ev.success_rate:.1%} ({ev.trials} trials)")
    ax.axhline(60, color="0.4", ls="--", lw=1, label="thesis' robot after learning (≈ 60 %)")
    ax.set_xlabel("trials")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title("success against trials\n(each round draws from the density learned so far)", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)


def _grasps(ax, obj, poses, ok, title: str, shown: int = 250) -> None:
    v = obj.vertices[:: max(1, len(obj.vertices) // 1500)]
    ax.scatter(v[:, 0], v[:, 1], v[:, 2], s=1, c="0.75", depthshade=False)
    approach = matrix_from_quat(poses[:, 3:])[:, :, 2] * 0.02
    rng = np.random.default_rng(0)
    for sel, colour in ((~ok, "indianred"), (ok, "seagreen")):
        idx = np.flatnonzero(sel)
        idx = idx[rng.permutation(len(idx))[:shown]]
        ax.quiver(poses[idx, 0], poses[idx, 1], poses[idx, 2], approach[idx, 0], approach[idx, 1],
                  approach[idx, 2], color=colour, linewidth=0.6)
    ax.set_title(title + "\napproach axes: green success, red failure", fontsize=9)
    ax.set_box_aspect((1, 1, 0.9))
    ax.set_xticklabels([]), ax.set_yticklabels([]), ax.set_zticklabels([])


def _bandwidths(ax, learning) -> None:
    sel = [(r.round, r.bandwidths) for r in learning if r.bandwidths is not None]
    if not sel:
        ax.set_axis_off()
        return
    k = [s[0] for s in sel]
    ax.plot(k, [b.position_bandwidth * 1e3 for _, b in sel], "o-", color="tab:blue", label="σ_t (mm)")
    ax.set_xlabel("density learned after round")
    ax.set_ylabel("σ_t (mm)", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(k, [np.degrees(b.orientation_bandwidth) for _, b in sel], "s--", color="tab:orange")
    ax2.set_ylabel("σ_r (degrees)", color="tab:orange")
    ax.set_title("bandwidths chosen from the trials\n(predicted success of the density's draws)", fontsize=9)
    ax.set_xticks(k)


def _reasons(ax, res) -> None:
    t = res.trials
    rounds = sorted(set(t.round.tolist()))
    bottom = np.zeros(len(rounds))
    for reason, colour in _REASON_COLOURS.items():
        frac = np.array([np.mean(t.reason[t.round == k] == reason) for k in rounds]) * 100
        if frac.any():
            ax.bar(range(len(rounds)), frac, bottom=bottom, color=colour, label=reason)
            bottom += frac
    labels = [("eval" if res.evaluation is not None and k == res.evaluation.round else str(k)) for k in rounds]
    ax.set_xticks(range(len(rounds)), labels)
    ax.set_xlabel("round")
    ax.set_ylabel("% of the round's trials")
    ax.set_title("outcomes per round", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")


def _robot(ax, attempts) -> None:
    if not attempts:
        ax.text(0.5, 0.5, "robot scenario not run", ha="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    groups = [("estimated pose", [a for a in attempts if not a.pose_given]),
              ("true pose given", [a for a in attempts if a.pose_given])]
    rates = [100 * np.mean([a.success for a in g]) if g else 0 for _, g in groups]
    bars = ax.bar([g[0] for g in groups], rates, color=["steelblue", "slategray"])
    for b, (_, g), r in zip(bars, groups, rates):
        ax.text(b.get_x() + b.get_width() / 2, r + 1, f"{sum(a.success for a in g)}/{len(g)}", ha="center")
    est = groups[0][1]
    err = np.median([a.pose_error[0] for a in est]) * 1e3 if est else float("nan")
    ang = np.degrees(np.median([a.pose_error[1] for a in est])) if est else float("nan")
    ax.set_ylim(0, 105)
    ax.set_ylabel("grasp success (%)")
    ax.set_title(f"robot scenario (robot.png): drop, scan, pose estimate,\n"
                 f"most likely reachable grasp; median pose error {err:.1f} mm, {ang:.1f}°", fontsize=9)
