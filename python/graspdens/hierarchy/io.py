"""Hierarchical models in one ``.npz`` file, written atomically like a density's.

Fields: ``format``; the flat model's ``particles``, ``weights``, kernel (``position_bandwidth``,
``orientation_bandwidth``, ``kernel``, ``cutoff``) and optional ``appearance`` /
``appearance_bandwidth``; per part ``frames`` ``(P, 7)``, ``parents`` ``(P,)``, and the
concatenated flat-particle indices ``members`` with offsets ``member_offsets`` ``(P + 1,)``;
the relation kernels ``relation_bandwidths`` ``(2,)``; ``settings`` as JSON. Leaf densities and
relation densities are rebuilt from these (they are the flat particles moved into the leaf
frames, and single-particle SE(3) densities at ``F_parent⁻¹ ∘ F_child``), so the file holds each
number once and a reload reproduces every density to rounding.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from ..conventions import compose_poses, invert_pose
from ..density import R3S2Density, SE3Density
from .model import HierarchicalModel, Part, _subset

__all__ = ["load_hierarchy", "save_hierarchy"]

_FORMAT = "graspdens-hierarchy-1"


def save_hierarchy(model: HierarchicalModel, path) -> Path:
    """Write ``model`` to ``path`` (``.npz`` appended when missing); returns the path written."""
    if not isinstance(model, HierarchicalModel):
        raise TypeError(f"model must be a HierarchicalModel, got {type(model).__name__}")
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = model.flat
    members = [p.particles for p in model.parts]
    offsets = np.concatenate([[0], np.cumsum([len(m) for m in members])]).astype(np.int64)
    rel = next((p.relation for p in model.parts if p.relation is not None), None)
    fields = dict(
        format=np.array(_FORMAT), particles=flat.particles, weights=flat.weights,
        position_bandwidth=np.float64(flat.position_bandwidth),
        orientation_bandwidth=np.float64(flat.orientation_bandwidth), kernel=np.array(flat.kernel),
        cutoff=np.float64(flat.cutoff), frames=np.array([p.frame for p in model.parts]),
        parents=np.array([p.parent for p in model.parts], dtype=np.int64),
        members=np.concatenate(members).astype(np.int64), member_offsets=offsets,
        relation_bandwidths=np.array([rel.position_bandwidth, rel.orientation_bandwidth] if rel else [1.0, 1.0]),
        settings=np.array(json.dumps(model.settings)))
    if flat.appearance is not None:
        fields.update(appearance=flat.appearance, appearance_bandwidth=np.float64(flat.appearance_bandwidth))
    atomic_write(path, lambda f: np.savez(f, **fields))
    return path


def load_hierarchy(path) -> HierarchicalModel:
    """Read a model written by :func:`save_hierarchy`; ``ValueError`` for other or damaged files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no hierarchical model at {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not a readable .npz file: {e}") from None
    if str(data.get("format", "")) != _FORMAT:
        raise ValueError(f"{path} is not a graspdens hierarchical model (format {_FORMAT!r})")
    try:
        return _rebuild(data)
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise ValueError(f"{path} holds a damaged hierarchical model: {e}") from None


def _rebuild(z: dict) -> HierarchicalModel:
    app = z.get("appearance")
    flat = R3S2Density(z["particles"], z["weights"], position_bandwidth=float(z["position_bandwidth"]),
                       orientation_bandwidth=float(z["orientation_bandwidth"]), kernel=str(z["kernel"]),
                       cutoff=float(z["cutoff"]), appearance=app,
                       appearance_bandwidth=None if app is None else float(z["appearance_bandwidth"]))
    frames, parents = np.asarray(z["frames"], dtype=np.float64), np.asarray(z["parents"], dtype=np.int64)
    off, members = z["member_offsets"], z["members"]
    n_parts = len(frames)
    if frames.shape != (n_parts, 7) or parents.shape != (n_parts,) or off.shape != (n_parts + 1,):
        raise ValueError("inconsistent part arrays")
    if not (np.all(parents[:-1] > np.arange(n_parts - 1)) and parents[-1] == -1):
        raise ValueError("every part's parent must come after it and the last part must be the root")
    if members.size and (members.min() < 0 or members.max() >= len(flat)):
        raise ValueError("part members index particles the model does not have")
    st, sr = (float(v) for v in z["relation_bandwidths"])
    children = [tuple(int(c) for c in np.flatnonzero(parents == k)) for k in range(n_parts)]
    parts = []
    for k in range(n_parts):
        idx = np.asarray(members[off[k]:off[k + 1]], dtype=np.int64)
        density = _subset(flat, idx).transformed(invert_pose(frames[k])) if not children[k] else None
        relation = None
        if parents[k] >= 0:
            mode = compose_poses(invert_pose(frames[parents[k]]), frames[k])
            relation = SE3Density(mode[None], position_bandwidth=st, orientation_bandwidth=sr)
        parts.append(Part(index=k, frame=frames[k], parent=int(parents[k]), children=children[k],
                          particles=idx, density=density, relation=relation))
    return HierarchicalModel(flat=flat, parts=tuple(parts), settings=json.loads(str(z["settings"])))
