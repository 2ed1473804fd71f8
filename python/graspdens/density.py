"""Densities on SE(3) and R³×S² (thesis Chapter 2): weighted particles with Gaussian × antipodal
von Mises–Fisher kernels, computed by the Rust core (parallel, GIL released).

Bandwidths: ``position_bandwidth`` σ_t in metres; ``orientation_bandwidth`` σ_r an angle in
radians for every kernel — the concentration is ``κ = 1/(1 − cos(σ_r/2))`` on quaternions and
``κ = 1/(1 − cos σ_r)`` on S², so the unnormalised orientation factor falls to ``e⁻¹`` at that
angle (Nuklei's convention).

Evaluation: ``method="linear"`` sums every kernel exactly; ``"kdtree"`` visits only particles
within ``cutoff · σ_t`` and drops kernels whose exponent is below ``−cutoff²/2`` (Eq. 2.21), which
under-estimates the unnormalised density by at most :attr:`truncation_bound`
``= 2 e^{−cutoff²/2} + 2·10⁻¹⁵`` (weights sum to one; the second term bounds the vectorised
exponential's rounding); ``"auto"`` (default) uses the tree from 64 particles on.

Appearance (R³×S² only, optional): ``appearance=`` gives each particle a colour pair
``(c₁, c₂)`` — RGB floats in [0, 1], ``(n, 6)``, or one surface colour ``(n, 3)`` stored as
``c₁ = c₂`` — and ``appearance_bandwidth`` σ_c (default :data:`DEFAULT_APPEARANCE_BANDWIDTH`,
RGB units). A query with colours ``c'`` then sees each kernel multiplied by
``A = exp(−d²/(2σ_c²))``, ``d² = min(|c₁−c₁'|² + |c₂−c₂'|², |c₁−c₂'|² + |c₂−c₁'|²)`` (edge sides
have no order), an unnormalised factor ≤ 1: the density is unchanged where colours agree.
Pose scores and cross-correlations use it when both densities carry colours; see
``docs/vision.md``.

Limits (``docs/densities.md``): bandwidths must lie where the kernel's arithmetic is exact —
σ_t in [1e-9, 1e9] m, σ_r in [1e-4, π] rad, σ_c in [1e-9, 1e9]; counts (``sample``,
``resample``, ``n_samples``) at most :data:`MAX_ROWS` rows and :data:`MAX_BYTES` bytes per call.
Anything else is a ``ValueError`` naming the value and the limit, checked before any memory is
allocated; non-numbers (strings, complex) are a ``TypeError``.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from ._atomic import atomic_write
from .conventions import as_pose, real_array, real_scalar

__all__ = ["DEFAULT_APPEARANCE_BANDWIDTH", "MAX_BYTES", "MAX_ROWS", "SE3Density", "R3S2Density", "load_density"]

#: Most rows one call may produce (``sample``, ``resample``, Monte Carlo draws): 2³¹.
MAX_ROWS: int = _core.MAX_ROWS
#: Most bytes the rows of one call may occupy (8 GiB); the limit on ``n`` is this over the bytes
#: per row, which the error message states.
MAX_BYTES: int = _core.MAX_BYTES

#: Default appearance bandwidth σ_c, RGB units in [0, 1] (why 0.1: docs/vision.md).
DEFAULT_APPEARANCE_BANDWIDTH = 0.1

_D = TypeVar("_D", bound="_Density")
_FORMAT = "graspdens.density/1"


def _seed(seed: int | None) -> int:
    if seed is None:
        return secrets.randbits(64)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int or None, got {type(seed).__name__}")
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return int(seed)


def _count(n: int, name: str = "n") -> int:
    """A row count in ``[0, MAX_ROWS]`` (the core then checks the bytes it needs)."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(n).__name__}")
    if n < 0:
        raise ValueError(f"{name} must be >= 0, got {n}")
    if n > MAX_ROWS:
        raise ValueError(f"{name} = {n} is too large: at most MAX_ROWS = {MAX_ROWS} rows (and "
                         f"MAX_BYTES = {MAX_BYTES} bytes) per call")
    return int(n)


def as_rows(a: ArrayLike, cols: int, name: str) -> NDArray[np.float64]:
    """``a`` as a C-contiguous float64 ``(n, cols)`` array (a single row may be given as ``(cols,)``);
    ``TypeError`` for anything but real numbers (:func:`graspdens.conventions.real_array`)."""
    arr = real_array(a, name)
    if arr.ndim == 1 and arr.shape[0] == cols:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must have shape (n, {cols}), got {arr.shape}")
    return np.ascontiguousarray(arr)


def _appearance_arg(a: ArrayLike, n: int) -> NDArray[np.float64]:
    """Colour pairs as a C-contiguous float64 ``(n, 3)`` or ``(n, 6)`` array (values checked in Rust)."""
    if isinstance(a, (str, bytes)):
        raise TypeError("appearance must be an array of RGB colours, got a string")
    arr = real_array(a, "appearance")
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise ValueError(f"appearance must have shape ({n}, 3) (one RGB colour per particle) or "
                         f"({n}, 6) (the colours of both sides of an edge), got {arr.shape}")
    if arr.shape[0] != n:
        raise ValueError(f"appearance has {arr.shape[0]} rows but there are {n} particles")
    if not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"appearance[{i}] has a NaN or infinite colour; colours are RGB floats in [0, 1]")
    if arr.size and (arr.min() < 0.0 or arr.max() > 1.0):
        raise ValueError(f"appearance values must lie in [0, 1] (RGB floats; divide 8-bit colours by 255), "
                         f"got a range [{arr.min():g}, {arr.max():g}]")
    return np.ascontiguousarray(arr)


def _appearance_bandwidth(x: float | None) -> float:
    if x is None:
        return DEFAULT_APPEARANCE_BANDWIDTH
    x = _bandwidth(x, "appearance_bandwidth")
    lo, hi = _core.APPEARANCE_BANDWIDTH_RANGE
    if not lo <= x <= hi:
        raise ValueError(f"appearance_bandwidth must lie in [{lo:g}, {hi:g}] RGB units (colours in [0, 1]), got {x}")
    return x


def _bandwidth(x: float, name: str) -> float:
    """A real number (ranges are checked by the core, which names them)."""
    return real_scalar(x, name)


def _kernel_name(kernel: object) -> str:
    if not isinstance(kernel, str):
        raise TypeError(f"kernel must be a str, got {type(kernel).__name__}")
    return kernel


class _Density:
    """Shared implementation of :class:`SE3Density` and :class:`R3S2Density`."""

    _core_cls: ClassVar[type]
    _cols: ClassVar[int]
    _layout: ClassVar[str]

    __slots__ = ("_impl",)

    def __init__(
        self,
        particles: ArrayLike,
        weights: ArrayLike | None = None,
        *,
        position_bandwidth: float,
        orientation_bandwidth: float,
        kernel: str = "gaussian",
        cutoff: float = _core.DEFAULT_CUTOFF,
        _appearance: tuple | None = None,
    ) -> None:
        rows = as_rows(particles, self._cols, "particles")
        w = None
        if weights is not None:
            w = np.ascontiguousarray(real_array(weights, "weights"))
            if w.shape != (rows.shape[0],):
                raise ValueError(f"weights must have shape ({rows.shape[0]},), got {w.shape}")
        if not isinstance(kernel, str):
            raise TypeError(f"kernel must be a str, got {type(kernel).__name__}")
        app, sc = None, None
        if _appearance is not None and _appearance[0] is not None:
            app = _appearance_arg(_appearance[0], rows.shape[0])
            sc = _appearance_bandwidth(_appearance[1])
        self._impl = self._core_cls(
            rows, w, _bandwidth(position_bandwidth, "position_bandwidth"),
            _bandwidth(orientation_bandwidth, "orientation_bandwidth"), kernel, _bandwidth(cutoff, "cutoff"),
            app, sc,
        )

    @classmethod
    def _wrap(cls: type[_D], impl: object) -> _D:
        obj = cls.__new__(cls)
        obj._impl = impl
        return obj

    # --- particles and parameters -------------------------------------------------------------
    @property
    def particles(self) -> NDArray[np.float64]:
        """Particle rows (a copy), ``(n, 7)`` or ``(n, 6)``."""
        return self._impl.particles

    @property
    def weights(self) -> NDArray[np.float64]:
        """Particle weights (a copy), summing to one."""
        return self._impl.weights

    @property
    def positions(self) -> NDArray[np.float64]:
        return self.particles[:, :3]

    @property
    def orientations(self) -> NDArray[np.float64]:
        return self.particles[:, 3:]

    @property
    def position_bandwidth(self) -> float:
        """σ_t, metres."""
        return self._impl.position_bandwidth

    @property
    def orientation_bandwidth(self) -> float:
        """σ_r, radians."""
        return self._impl.orientation_bandwidth

    @property
    def kappa(self) -> float:
        """vMF concentration κ derived from σ_r."""
        return self._impl.kappa

    @property
    def kernel(self) -> str:
        return self._impl.kernel

    @property
    def cutoff(self) -> float:
        """Kd-tree truncation cutoff in position bandwidths."""
        return self._impl.cutoff

    @property
    def truncation_bound(self) -> float:
        """Bound on ``linear − kdtree`` of unnormalised values (multiply by ``exp(log_normalizer)``
        for normalised ones)."""
        return self._impl.truncation_bound

    @property
    def log_normalizer(self) -> float:
        """``ln`` of the factor turning unnormalised kernel values into normalised ones."""
        return self._impl.log_normalizer

    def __len__(self) -> int:
        return len(self._impl)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n={len(self)}, position_bandwidth={self.position_bandwidth:g} m, "
            f"orientation_bandwidth={self.orientation_bandwidth:g} rad, kernel={self.kernel!r})"
        )

    # --- the operations of Chapter 2 --------------------------------------------------------
    def evaluate(self, points: ArrayLike, *, normalized: bool = False, method: str = "auto") -> NDArray[np.float64]:
        """Density values at ``points`` ``(m, cols)`` (Eq. 2.2), weights summed to one.

        ``normalized=False`` uses unnormalised kernels (value ≈ 1 at a kernel's centre, Eq. 2.12);
        ``normalized=True`` gives a density integrating to one over R³ × S³ (or R³ × S²) with the
        uniform measure on the sphere. ``method``: ``"auto"``, ``"linear"`` or ``"kdtree"``.
        """
        return self._impl.evaluate(as_rows(points, self._cols, "points"), bool(normalized), str(method))

    def sample(self, n: int, *, seed: int | None = None) -> NDArray[np.float64]:
        """``n`` random variates ``(n, cols)``: a particle ∝ weight, then its kernel (Eq. 2.3).

        Identical for a given seed whatever the number of threads.
        """
        return self._impl.sample(_count(n), _seed(seed))

    def resample(self: _D, n: int, *, seed: int | None = None) -> _D:
        """``n`` particles chosen by systematic resampling (Douc et al. 2005), uniform weights."""
        n = _count(n)
        if n == 0:
            raise ValueError("resample needs n >= 1")
        return self._wrap(self._impl.resample(n, _seed(seed)))

    def transformed(self: _D, pose: ArrayLike) -> _D:
        """The density moved by the rigid motion ``pose`` ``[x y z qw qx qy qz]``."""
        return self._wrap(self._impl.transformed(as_pose(pose)))

    def with_bandwidths(
        self: _D,
        *,
        position_bandwidth: float | None = None,
        orientation_bandwidth: float | None = None,
        kernel: str | None = None,
        cutoff: float | None = None,
    ) -> _D:
        """The same particles with other bandwidths or kernel."""
        return self._wrap(self._impl.with_kernel(
            _bandwidth(self.position_bandwidth if position_bandwidth is None else position_bandwidth, "position_bandwidth"),
            _bandwidth(self.orientation_bandwidth if orientation_bandwidth is None else orientation_bandwidth, "orientation_bandwidth"),
            self.kernel if kernel is None else _kernel_name(kernel),
            _bandwidth(self.cutoff if cutoff is None else cutoff, "cutoff"),
        ))

    def integrate_product(self, other: _Density, *, n_samples: int = 10_000, seed: int | None = None) -> float:
        """``∫ self · other`` of the normalised densities by Monte Carlo with ``n_samples`` draws
        from ``other`` (Eq. 2.22)."""
        self._check_same_space(other)
        n = _count(n_samples, "n_samples")
        if n == 0:
            raise ValueError("n_samples must be >= 1")
        return self._impl.integrate_product(other._impl, n, _seed(seed), "auto")

    def _check_same_space(self, other: object) -> None:
        if type(other) is not type(self):
            raise TypeError(f"expected a {type(self).__name__}, got {type(other).__name__}")

    # --- files ------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the density to one ``.npz`` file (atomically); :func:`load_density` reads it back
        bit for bit."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        fields = dict(format=np.array(_FORMAT), type=np.array(type(self).__name__),
                      particles=self.particles, weights=self.weights,
                      position_bandwidth=np.float64(self.position_bandwidth),
                      orientation_bandwidth=np.float64(self.orientation_bandwidth),
                      kernel=np.array(self.kernel), cutoff=np.float64(self.cutoff),
                      **self._appearance_fields())
        atomic_write(path, lambda f: np.savez(f, **fields))
        return path

    def _appearance_fields(self) -> dict:
        """Extra ``.npz`` fields of a coloured density (none for colour-blind ones)."""
        return {}

    @classmethod
    def load(cls: type[_D], path: str | os.PathLike[str]) -> _D:
        """Read a density written by :meth:`save`."""
        d = load_density(path)
        if not isinstance(d, cls):
            raise ValueError(f"{path} holds a {type(d).__name__}, not a {cls.__name__}")
        return d

    def __reduce__(self) -> tuple:
        f = self._appearance_fields()
        return (_rebuild, (type(self).__name__, self.particles, self.weights, self.position_bandwidth,
                           self.orientation_bandwidth, self.kernel, self.cutoff,
                           f.get("appearance"), f.get("appearance_bandwidth")))


class SE3Density(_Density):
    """A density on SE(3): particles ``(n, 7)`` ``[x y z qw qx qy qz]``, Gaussian position kernel ×
    pair of antipodal vMF on S³ (Eq. 2.7–2.12), or ``kernel="nuklei"`` (triangular × Nuklei's)."""

    _core_cls = _core.SE3Density
    _cols = 7
    _layout = "x y z qw qx qy qz"
    __slots__ = ()

    def cross_correlation(self, other: SE3Density, poses: ArrayLike, *, n_samples: int = 1000,
                          seed: int | None = None, normalized: bool = False) -> NDArray[np.float64]:
        from .correlation import cross_correlation

        return cross_correlation(self, other, poses, n_samples=n_samples, seed=seed, normalized=normalized)


class R3S2Density(_Density):
    """A density on R³×S² with axial orientations: particles ``(n, 6)`` ``[x y z nx ny nz]``,
    Gaussian × pair of antipodal vMF on S² (Eq. 2.16–2.20).

    Optional colours: ``appearance`` ``(n, 6)`` colour pairs ``[r₁ g₁ b₁ r₂ g₂ b₂]`` (the two sides
    of an edge) or ``(n, 3)`` one colour per particle (a surface point), RGB floats in [0, 1];
    ``appearance_bandwidth`` σ_c in the same units (default 0.1). See the module docstring.
    """

    _core_cls = _core.R3S2Density
    _cols = 6
    _layout = "x y z nx ny nz"
    __slots__ = ()

    def __init__(
        self,
        particles: ArrayLike,
        weights: ArrayLike | None = None,
        *,
        position_bandwidth: float,
        orientation_bandwidth: float,
        kernel: str = "gaussian",
        cutoff: float = _core.DEFAULT_CUTOFF,
        appearance: ArrayLike | None = None,
        appearance_bandwidth: float | None = None,
    ) -> None:
        if appearance is None and appearance_bandwidth is not None:
            raise ValueError("appearance_bandwidth was given without appearance")
        super().__init__(particles, weights, position_bandwidth=position_bandwidth,
                         orientation_bandwidth=orientation_bandwidth, kernel=kernel, cutoff=cutoff,
                         _appearance=(appearance, appearance_bandwidth))

    @property
    def appearance(self) -> NDArray[np.float64] | None:
        """Colour pairs ``(n, 6)`` ``[r₁ g₁ b₁ r₂ g₂ b₂]`` in [0, 1] (a copy; surface colours
        have ``c₁ = c₂``), or ``None`` for a colour-blind density."""
        return self._impl.appearance

    @property
    def appearance_bandwidth(self) -> float | None:
        """σ_c of the appearance factor (RGB units), or ``None`` without appearance."""
        return self._impl.appearance_bandwidth

    def with_appearance(self, appearance: ArrayLike | None, *,
                        appearance_bandwidth: float | None = None) -> R3S2Density:
        """The same particles and kernel with other colours, ``(n, 3)`` or ``(n, 6)`` in [0, 1];
        ``None`` gives the colour-blind density. σ_c defaults to the current one (else 0.1)."""
        if appearance is None:
            if appearance_bandwidth is not None:
                raise ValueError("appearance_bandwidth was given without appearance")
            return self._wrap(self._impl.with_appearance(None, None))
        if appearance_bandwidth is None:
            appearance_bandwidth = self.appearance_bandwidth
        return self._wrap(self._impl.with_appearance(_appearance_arg(appearance, len(self)),
                                                     _appearance_bandwidth(appearance_bandwidth)))

    def evaluate(self, points: ArrayLike, *, normalized: bool = False, method: str = "auto",
                 appearance: ArrayLike | None = None) -> NDArray[np.float64]:
        """Density values at ``points`` ``(m, 6)``, see :meth:`SE3Density.evaluate`.

        With ``appearance`` (query colours ``(m, 3)`` or ``(m, 6)`` in [0, 1]; needs a coloured
        density) each kernel is multiplied by its appearance factor ``A ≤ 1``.
        """
        if appearance is None:
            return super().evaluate(points, normalized=normalized, method=method)
        if self.appearance is None:
            raise ValueError("this density carries no appearance: build it with appearance=..., "
                             "or evaluate without colours")
        rows = as_rows(points, self._cols, "points")
        return self._impl.evaluate_appearance(rows, _appearance_arg(appearance, rows.shape[0]),
                                              bool(normalized), str(method))

    def _appearance_fields(self) -> dict:
        a = self.appearance
        if a is None:
            return {}
        return {"appearance": a, "appearance_bandwidth": np.float64(self.appearance_bandwidth)}

    def __repr__(self) -> str:
        base = super().__repr__()
        if self.appearance_bandwidth is None:
            return base
        return base[:-1] + f", appearance_bandwidth={self.appearance_bandwidth:g})"


_TYPES: dict[str, type[_Density]] = {"SE3Density": SE3Density, "R3S2Density": R3S2Density}


def _rebuild(name: str, particles, weights, st, sr, kernel, cutoff, appearance=None,
             appearance_bandwidth=None) -> _Density:
    extra = {} if appearance is None else {"appearance": appearance, "appearance_bandwidth": appearance_bandwidth}
    return _TYPES[name](particles, weights, position_bandwidth=st, orientation_bandwidth=sr, kernel=kernel,
                        cutoff=cutoff, **extra)


def load_density(path: str | os.PathLike[str]) -> SE3Density | R3S2Density:
    """Read a density file written by :meth:`SE3Density.save` / :meth:`R3S2Density.save`."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no density file at {path}")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, EOFError, ValueError) as e:
        raise ValueError(f"{path} is not a readable .npz density file: {e}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"{path} is not a graspdens density file (a plain .npy array)")
    with z:
        try:
            fmt = str(z["format"])
            if fmt != _FORMAT:
                raise ValueError(f"{path}: unknown format {fmt!r} (expected {_FORMAT!r})")
            name = str(z["type"])
            if name not in _TYPES:
                raise ValueError(f"{path}: unknown density type {name!r}")
            # Appearance fields are optional (colour-blind files have none).
            app = z["appearance"] if "appearance" in z.files else None
            sc = float(z["appearance_bandwidth"]) if app is not None else None
            if app is not None and name != "R3S2Density":
                raise ValueError(f"{path}: appearance is only defined for R3S2Density, not {name}")
            return _rebuild(name, z["particles"], z["weights"], float(z["position_bandwidth"]),
                            float(z["orientation_bandwidth"]), str(z["kernel"]), float(z["cutoff"]), app, sc)
        except KeyError as e:
            raise ValueError(f"{path} is not a graspdens density file (missing {e})") from None
