"""Hierarchical visual models (thesis Chapter 3, Detry et al. PAMI 2009; SPEC §11).

A model is a tree of parts. Every part ``k`` has a frame ``F_k`` (its pose in the object frame,
``(7,)`` ``[x y z qw qx qy qz]``). A *leaf* carries a density of primitives (R³×S² surface points
or edge segments) expressed in its own frame; an *inner* part carries, for each child ``c``, an
SE(3) density of the child's pose relative to it, ``T_c ~ ψ_{p→c}`` (mode ``F_p⁻¹ ∘ F_c``). Placing
each leaf by the tree, ``F_leaf = T_root→…→T_leaf``, and summing the leaves with weights
``|leaf| / |model|`` gives back the flat model (:meth:`HierarchicalModel.placed_leaves`).

Learning (:func:`learn_hierarchy`) is bottom-up:

1. **Leaves** — k-means (k-means++ seeding, Lloyd iterations) of the primitives with the
   normal-aware squared distance ``|p − p'|² + w² (1 − (n·n')²)`` — the axial normal term is
   ``½‖nnᵀ − n'n'ᵀ‖²_F``, so ``n ≡ −n`` — with ``w = normal_weight × diameter``;
2. **Inner parts** — agglomerative merging, two parts at a time, of the pair whose union has
   the smallest increase of the positions' within-part sum of squares (Ward's criterion), until
   one part (the object) remains: a binary tree of ``2·leaves − 1`` parts.

Part frames: origin at the part's particle centroid, axes its principal directions (right
handed, each axis pointing so that the third central moment along it is non-negative, which
makes the frame reproducible). The root's frame is the object frame itself, so a pose of the
hierarchy is a pose of the flat model.

Defaults (``docs/hierarchy.md``): ``leaves = 6`` (a bunny: head and ears, back, haunch, feet,
…; each leaf keeps ≥ ``min_leaf_particles = 64`` particles, enough for point-pair votes);
``normal_weight = 0.1`` of the diameter (two primitives with perpendicular normals are as far as
two primitives a tenth of the object apart, which cuts at creases without fragmenting curved
surfaces); relation kernels ``σ_t`` = the model's position bandwidth and ``σ_r = 0.05 rad`` —
a model learned from one rigid flat model has exact relative part poses, so the relation
densities only need to absorb the scene's noise.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..conventions import compose_poses, invert_pose, quat_from_matrix, real_scalar
from ..density import R3S2Density, SE3Density, _seed

__all__ = ["DEFAULT_LEAVES", "DEFAULT_MIN_LEAF_PARTICLES", "DEFAULT_NORMAL_WEIGHT",
           "DEFAULT_RELATION_ORIENTATION_BANDWIDTH", "HierarchicalModel", "Part", "learn_hierarchy"]

#: Default number of leaf parts.
DEFAULT_LEAVES = 6
#: Fewest particles a leaf may have (smaller clusters are merged into their nearest neighbour).
DEFAULT_MIN_LEAF_PARTICLES = 64
#: Weight of the axial normal term of the clustering distance, as a fraction of the diameter.
DEFAULT_NORMAL_WEIGHT = 0.1
#: σ_r (radians) of the parent → child relation densities.
DEFAULT_RELATION_ORIENTATION_BANDWIDTH = 0.05
_IDENTITY = np.array([0.0, 0, 0, 1, 0, 0, 0])


@dataclass(frozen=True)
class Part:
    """One node of the tree.

    ``frame``: the part's pose in the object frame ``(7,)``; ``parent``: index of the parent part
    (``-1`` for the root); ``children``: indices of the child parts (empty for a leaf);
    ``density``: a leaf's R³×S² density in the part's own frame (``None`` for inner parts);
    ``relation``: the SE(3) density of this part's pose in its parent's frame (``None`` for the
    root); ``particles``: indices of the flat model's particles below the part.
    """

    index: int
    frame: NDArray[np.float64]
    parent: int
    children: tuple[int, ...]
    particles: NDArray[np.int64]
    density: R3S2Density | None = None
    relation: SE3Density | None = None

    @property
    def is_leaf(self) -> bool:
        return not self.children


@dataclass(frozen=True)
class HierarchicalModel:
    """A tree of parts over a flat R³×S² model (see the module docstring).

    ``parts[root]`` is the object; leaves come first (``parts[:n_leaves]``), parents after their
    children. ``flat`` is the model the tree was learned from (the one-part hierarchy); ``settings``
    records the learning parameters.
    """

    flat: R3S2Density
    parts: tuple[Part, ...]
    settings: dict = field(default_factory=dict)

    # --- structure -------------------------------------------------------------------------
    @property
    def root(self) -> int:
        return len(self.parts) - 1

    @property
    def leaves(self) -> list[int]:
        return [p.index for p in self.parts if p.is_leaf]

    @property
    def depth(self) -> int:
        """Number of levels (1 for a one-part model)."""
        def down(k: int) -> int:
            return 1 + max((down(c) for c in self.parts[k].children), default=0)
        return down(self.root)

    def __len__(self) -> int:
        return len(self.parts)

    def __repr__(self) -> str:
        return (f"HierarchicalModel({len(self.parts)} parts, {len(self.leaves)} leaves, depth {self.depth}, "
                f"{len(self.flat)} particles)")

    def leaf_labels(self) -> NDArray[np.int64]:
        """Leaf index of each flat-model particle ``(n,)``."""
        labels = np.full(len(self.flat), -1, dtype=np.int64)
        for k in self.leaves:
            labels[self.parts[k].particles] = k
        return labels

    def part_density(self, k: int) -> R3S2Density:
        """The primitives below part ``k`` as one R³×S² density in the *object* frame (the flat
        model restricted to the part: what a part's visibility is measured with)."""
        if not isinstance(k, (int, np.integer)) or not 0 <= k < len(self.parts):
            raise ValueError(f"part index must be an int in [0, {len(self.parts) - 1}], got {k!r}")
        return _subset(self.flat, self.parts[k].particles)

    # --- the tree's geometry -------------------------------------------------------------------
    def placed_frames(self, *, sample: bool = False, seed: int | None = None) -> NDArray[np.float64]:
        """Object-frame pose of every part ``(parts, 7)``, composed from the root down through the
        relation densities: their modes (``sample=False``, which gives back ``part.frame``), or
        one draw of each (``sample=True``)."""
        rng_seed = _seed(seed)
        frames = np.zeros((len(self.parts), 7))
        frames[self.root] = _IDENTITY
        for k in range(self.root - 1, -1, -1):  # parents come after their children
            part = self.parts[k]
            if sample:
                rel = part.relation.sample(1, seed=(rng_seed + k) % 2**64)[0]
            else:
                rel = compose_poses(invert_pose(self.parts[part.parent].frame), part.frame)
            frames[k] = compose_poses(frames[part.parent], rel)
        return frames

    def placed_leaves(self, *, sample: bool = False, seed: int | None = None) -> R3S2Density:
        """The sum of the leaf densities placed by the tree, weighted by their share of the model's
        mass: one R³×S² density in the object frame equal to the flat model when the relations
        are taken at their modes."""
        frames = self.placed_frames(sample=sample, seed=seed)
        rows, weights = [], []
        fw = self.flat.weights
        for k in self.leaves:
            part = self.parts[k]
            placed = part.density.transformed(frames[k])
            rows.append(placed.particles)
            weights.append(placed.weights * fw[part.particles].sum())
        return R3S2Density(np.vstack(rows), np.concatenate(weights),
                           position_bandwidth=self.flat.position_bandwidth,
                           orientation_bandwidth=self.flat.orientation_bandwidth,
                           kernel=self.flat.kernel, cutoff=self.flat.cutoff)

    # --- files -------------------------------------------------------------------------------
    def save(self, path):
        """Write the model to one ``.npz`` file (see :mod:`graspdens.hierarchy.io`)."""
        from .io import save_hierarchy

        return save_hierarchy(self, path)


def _subset(d: R3S2Density, idx: NDArray[np.int64]) -> R3S2Density:
    app = d.appearance
    return R3S2Density(d.particles[idx], d.weights[idx], position_bandwidth=d.position_bandwidth,
                       orientation_bandwidth=d.orientation_bandwidth, kernel=d.kernel, cutoff=d.cutoff,
                       appearance=None if app is None else app[idx],
                       appearance_bandwidth=None if app is None else d.appearance_bandwidth)


def principal_frame(points: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pose ``(7,)`` of the weighted centroid with the principal axes (largest variance first,
    right handed, each axis oriented to non-negative third moment)."""
    w = weights / weights.sum()
    c = w @ points
    d = points - c
    cov = (d * w[:, None]).T @ d
    _, vec = np.linalg.eigh(cov)
    axes = vec[:, ::-1].copy()
    for i in range(2):
        if w @ (d @ axes[:, i]) ** 3 < 0:
            axes[:, i] = -axes[:, i]
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return np.concatenate([c, quat_from_matrix(axes)])


def _kmeans(features: NDArray[np.float64], k: int, rng: np.random.Generator, iterations: int = 50):
    """Lloyd's k-means with k-means++ seeding; labels ``(n,)``."""
    n = len(features)
    centres = [features[rng.integers(n)]]
    d2 = np.sum((features - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        total = d2.sum()
        pick = rng.choice(n, p=d2 / total) if total > 0 else rng.integers(n)
        centres.append(features[pick])
        d2 = np.minimum(d2, np.sum((features - features[pick]) ** 2, axis=1))
    c = np.array(centres)
    labels = np.zeros(n, dtype=np.int64)
    for it in range(iterations):
        dist = ((features[:, None, :] - c[None]) ** 2).sum(axis=2)
        new = np.argmin(dist, axis=1)
        if it and np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            members = features[labels == j]
            if len(members):
                c[j] = members.mean(axis=0)
    return labels


def _axial_features(d: R3S2Density, normal_weight: float) -> NDArray[np.float64]:
    """Rows ``[p, w·vech(nnᵀ)]`` whose squared distances are ``|Δp|² + w²(1 − (n·n')²)``."""
    p, n = d.particles[:, :3], d.particles[:, 3:]
    s = np.sqrt(2.0)
    outer = np.column_stack([n[:, 0] ** 2, n[:, 1] ** 2, n[:, 2] ** 2,
                             s * n[:, 0] * n[:, 1], s * n[:, 0] * n[:, 2], s * n[:, 1] * n[:, 2]])
    return np.hstack([p, normal_weight / s * outer])


def _count_arg(x, name: str, lo: int, hi: int) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(x).__name__} {x!r}"[:200])
    if not lo <= x <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {x}")
    return int(x)


def learn_hierarchy(flat: R3S2Density, *, leaves: int = DEFAULT_LEAVES,
                    min_leaf_particles: int = DEFAULT_MIN_LEAF_PARTICLES,
                    normal_weight: float = DEFAULT_NORMAL_WEIGHT,
                    relation_position_bandwidth: float | None = None,
                    relation_orientation_bandwidth: float = DEFAULT_RELATION_ORIENTATION_BANDWIDTH,
                    seed: int = 0) -> HierarchicalModel:
    """Learn a hierarchy bottom-up from a flat R³×S² model (module docstring for the method).

    ``leaves``: number of leaf parts (fewer when the model has fewer than
    ``leaves × min_leaf_particles`` particles; ``1`` gives the one-part model);
    ``normal_weight``: weight of the normal term, fraction of the model's diameter;
    ``relation_*_bandwidth``: kernels of the relation densities (σ_t metres, default the model's
    position bandwidth; σ_r radians). Deterministic for a ``seed``.
    """
    if not isinstance(flat, R3S2Density):
        raise TypeError(f"flat must be an R3S2Density (a visual model), got {type(flat).__name__}")
    leaves = _count_arg(leaves, "leaves", 1, 256)
    min_leaf = _count_arg(min_leaf_particles, "min_leaf_particles", 1, 10**7)
    w_n = real_scalar(normal_weight, "normal_weight")
    if not (np.isfinite(w_n) and w_n >= 0):
        raise ValueError(f"normal_weight must be a finite number >= 0, got {w_n}")
    sr = real_scalar(relation_orientation_bandwidth, "relation_orientation_bandwidth")
    st = flat.position_bandwidth if relation_position_bandwidth is None else real_scalar(
        relation_position_bandwidth, "relation_position_bandwidth")
    for name, v in (("relation_position_bandwidth", st), ("relation_orientation_bandwidth", sr)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v}")
    n = len(flat)
    k = max(1, min(leaves, n // min_leaf))
    pts = flat.particles[:, :3]
    diameter = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    rng = np.random.default_rng(seed)
    labels = _kmeans(_axial_features(flat, w_n * diameter), k, rng) if k > 1 else np.zeros(n, dtype=np.int64)
    groups = _enforce_min_size([np.flatnonzero(labels == j) for j in range(k)], pts, min_leaf)
    # Leaves in a reproducible order: by x, then y, then z of their centroids.
    groups.sort(key=lambda g: tuple(np.round(pts[g].mean(axis=0), 12)))
    members = [g for g in groups]
    children: list[tuple[int, ...]] = [() for _ in members]
    active = list(range(len(members)))
    while len(active) > 1:  # Ward's agglomeration, two parts at a time
        best = None
        for ai in range(len(active)):
            for bi in range(ai + 1, len(active)):
                a, b = members[active[ai]], members[active[bi]]
                ca, cb = pts[a].mean(axis=0), pts[b].mean(axis=0)
                cost = len(a) * len(b) / (len(a) + len(b)) * float(np.sum((ca - cb) ** 2))
                if best is None or cost < best[0]:
                    best = (cost, ai, bi)
        _, ai, bi = best
        a, b = active[ai], active[bi]
        members.append(np.sort(np.concatenate([members[a], members[b]])))
        children.append((a, b))
        active = [x for x in active if x not in (a, b)] + [len(members) - 1]
    parent = [-1] * len(members)
    for p, ch in enumerate(children):
        for c in ch:
            parent[c] = p
    root = len(members) - 1
    w = flat.weights
    frames = [(_IDENTITY.copy() if i == root else principal_frame(pts[g], w[g])) for i, g in enumerate(members)]
    parts = []
    for i, g in enumerate(members):
        density = None
        if not children[i]:
            density = _subset(flat, g).transformed(invert_pose(frames[i]))
        relation = None
        if parent[i] >= 0:
            mode = compose_poses(invert_pose(frames[parent[i]]), frames[i])
            relation = SE3Density(mode[None], position_bandwidth=st, orientation_bandwidth=sr)
        parts.append(Part(index=i, frame=frames[i], parent=parent[i], children=children[i],
                          particles=np.asarray(g, dtype=np.int64), density=density, relation=relation))
    settings = {"leaves": leaves, "min_leaf_particles": min_leaf, "normal_weight": w_n,
                "relation_position_bandwidth": st, "relation_orientation_bandwidth": sr, "seed": int(seed)}
    return HierarchicalModel(flat=flat, parts=tuple(parts), settings=settings)


def _enforce_min_size(groups: list, pts: NDArray[np.float64], min_size: int) -> list:
    """Merge clusters smaller than ``min_size`` into the cluster with the nearest centroid."""
    groups = [g for g in groups if len(g)]
    while len(groups) > 1:
        small = min(range(len(groups)), key=lambda i: len(groups[i]))
        if len(groups[small]) >= min_size:
            break
        c = pts[groups[small]].mean(axis=0)
        others = [i for i in range(len(groups)) if i != small]
        near = min(others, key=lambda i: float(np.sum((pts[groups[i]].mean(axis=0) - c) ** 2)))
        groups[near] = np.sort(np.concatenate([groups[near], groups[small]]))
        del groups[small]
    return groups
