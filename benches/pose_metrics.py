"""Pose-estimation error metrics of the benchmark (field practice, see data/scans/README.md).

All poses are 4 × 4 object → scene transforms; lengths in metres, angles in degrees.

* ADD (Hinterstoisser et al. 2012): mean distance between model points moved by the estimate
  and by the ground truth.
* ADI / ADD-S: mean distance from each model point moved by the estimate to the *closest*
  model point moved by the ground truth: tolerant to symmetries.
* success: ADD (ADI for symmetric objects) < 0.1 × model diameter.
* strict success: rotation error < 5° and translation error < 0.05 × diameter.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _apply(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


def add(est: np.ndarray, gt: np.ndarray, model: np.ndarray) -> float:
    """Average distance of model points (ADD), metres."""
    return float(np.linalg.norm(_apply(est, model) - _apply(gt, model), axis=1).mean())


def adi(est: np.ndarray, gt: np.ndarray, model: np.ndarray) -> float:
    """Average closest-point distance (ADI / ADD-S), metres."""
    d, _ = cKDTree(_apply(gt, model)).query(_apply(est, model))
    return float(d.mean())


def rotation_error_deg(est: np.ndarray, gt: np.ndarray) -> float:
    """Angle of ``R_est R_gt^T`` in degrees."""
    c = (np.trace(est[:3, :3] @ gt[:3, :3].T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error(est: np.ndarray, gt: np.ndarray) -> float:
    """Distance between the estimated and true translations, metres."""
    return float(np.linalg.norm(est[:3, 3] - gt[:3, 3]))


def evaluate(est: np.ndarray, gt: np.ndarray, model: np.ndarray, diameter: float,
             *, symmetric: bool = False) -> dict:
    """All metrics of one estimate as a JSON-ready dict."""
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if est.shape != (4, 4) or gt.shape != (4, 4):
        raise ValueError(f"poses must be 4x4, got {est.shape} and {gt.shape}")
    if not diameter > 0:
        raise ValueError(f"diameter must be > 0, got {diameter}")
    a, s = add(est, gt, model), adi(est, gt, model)
    rot, tr = rotation_error_deg(est, gt), translation_error(est, gt)
    return {
        "add": a, "adi": s, "rot_err_deg": rot, "trans_err": tr,
        "success": bool((s if symmetric else a) < 0.1 * diameter),
        "strict_success": bool(rot < 5.0 and tr < 0.05 * diameter),
    }
