//! `graspdens._core`: thin PyO3 bindings of `graspdens-core`.
//!
//! This crate only converts arrays, checks shapes, releases the GIL around the work and turns
//! core errors into `ValueError`. All mathematics lives in the core crate; the friendly Python
//! API (defaults, seeds, save/load) lives in `python/graspdens/`.

use graspdens_core as core;
use graspdens_core::{
    correlation, density::row_len, Density, EvalMethod, Kernel, KernelKind, Orientation, Pose,
};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn value_error(e: core::InvalidInput) -> PyErr {
    PyValueError::new_err(e.0)
}

/// Borrow a C-contiguous `(n, cols)` float64 array as a flat slice, naming it in errors.
fn rows_of<'a>(a: &'a PyReadonlyArray2<'_, f64>, cols: usize, what: &str) -> PyResult<&'a [f64]> {
    let shape = a.shape();
    if shape[1] != cols {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (n, {cols}), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be C-contiguous")))
}

fn to_2d<'py>(py: Python<'py>, flat: Vec<f64>, cols: usize) -> Bound<'py, PyArray2<f64>> {
    let n = flat.len() / cols;
    Array2::from_shape_vec((n, cols), flat)
        .expect("row-major buffer of n*cols")
        .into_pyarray(py)
}

/// Colour pairs from an `(n, 3)` or `(n, 6)` float array in [0, 1] and a bandwidth σ_c.
fn appearance_of(
    a: &PyReadonlyArray2<'_, f64>,
    sigma_c: Option<f64>,
) -> PyResult<core::Appearance> {
    let cols = a.shape()[1];
    if cols != 3 && cols != 6 {
        return Err(PyValueError::new_err(format!(
            "appearance must have shape (n, 3) (one RGB colour per particle) or (n, 6) (two), got ({}, {cols})",
            a.shape()[0]
        )));
    }
    let rows = rows_of(a, cols, "appearance")?;
    let sigma_c = sigma_c
        .ok_or_else(|| PyValueError::new_err("appearance_bandwidth is needed with appearance"))?;
    core::Appearance::from_rows(rows, cols, sigma_c).map_err(value_error)
}

fn pose_of(a: &[f64], what: &str) -> PyResult<Pose> {
    if a.len() != 7 {
        return Err(PyValueError::new_err(format!(
            "{what} must have 7 numbers [x y z qw qx qy qz], got {}",
            a.len()
        )));
    }
    if a[..3].iter().any(|c| !c.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what} has a non-finite translation"
        )));
    }
    let q = core::rotation::checked_unit_quat(&[a[3], a[4], a[5], a[6]], &|| what.to_string())
        .map_err(value_error)?;
    Ok(Pose {
        t: [a[0], a[1], a[2]],
        q,
    })
}

fn poses_of(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Vec<Pose>> {
    let rows = rows_of(a, 7, what)?;
    rows.chunks_exact(7)
        .enumerate()
        .map(|(i, r)| pose_of(r, &format!("{what}[{i}]")))
        .collect()
}

macro_rules! density_class {
    ($name:ident, $pyname:literal, $orient:ty) => {
        #[doc = concat!("Rust-side ", $pyname, "; use `graspdens.", $pyname, "`, which wraps it.")]
        #[pyclass(module = "graspdens._core", name = $pyname, frozen)]
        pub struct $name {
            inner: Density<$orient>,
        }

        impl $name {
            const COLS: usize = row_len::<$orient>();
        }

        #[pymethods]
        impl $name {
            #[new]
            #[pyo3(signature = (particles, weights, position_bandwidth, orientation_bandwidth, kernel, cutoff, appearance=None, appearance_bandwidth=None))]
            #[allow(clippy::too_many_arguments)]
            fn new(
                py: Python<'_>,
                particles: PyReadonlyArray2<'_, f64>,
                weights: Option<PyReadonlyArray1<'_, f64>>,
                position_bandwidth: f64,
                orientation_bandwidth: f64,
                kernel: &str,
                cutoff: f64,
                appearance: Option<PyReadonlyArray2<'_, f64>>,
                appearance_bandwidth: Option<f64>,
            ) -> PyResult<Self> {
                let kind = KernelKind::parse(kernel).map_err(value_error)?;
                let k = Kernel::<$orient>::new(kind, position_bandwidth, orientation_bandwidth, cutoff).map_err(value_error)?;
                let rows = rows_of(&particles, Self::COLS, "particles")?;
                let w = match &weights {
                    Some(w) => Some(w.as_slice().map_err(|_| PyValueError::new_err("weights must be C-contiguous"))?),
                    None => None,
                };
                let app = appearance.as_ref().map(|a| appearance_of(a, appearance_bandwidth)).transpose()?;
                let inner = py
                    .detach(|| Density::<$orient>::from_rows(rows, w, k).and_then(|d| d.with_appearance(app)))
                    .map_err(value_error)?;
                Ok(Self { inner })
            }

            /// Colour pairs `(n, 6)` `[r₁ g₁ b₁ r₂ g₂ b₂]` in [0, 1], or None.
            #[getter]
            fn appearance<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
                self.inner.appearance().map(|a| to_2d(py, a.colours().iter().flatten().copied().collect(), 6))
            }

            /// Appearance bandwidth σ_c (RGB units), or None.
            #[getter]
            fn appearance_bandwidth(&self) -> Option<f64> {
                self.inner.appearance().map(|a| a.sigma_c())
            }

            /// Same particles and kernel with other colours (`None`: colour-blind).
            #[pyo3(signature = (appearance, appearance_bandwidth=None))]
            fn with_appearance(&self, appearance: Option<PyReadonlyArray2<'_, f64>>, appearance_bandwidth: Option<f64>) -> PyResult<Self> {
                let app = appearance.as_ref().map(|a| appearance_of(a, appearance_bandwidth)).transpose()?;
                let inner = self.inner.clone().with_appearance(app).map_err(value_error)?;
                Ok(Self { inner })
            }

            /// Values at points with query colours `(m, 3)` or `(m, 6)` (appearance factor applied).
            fn evaluate_appearance<'py>(
                &self,
                py: Python<'py>,
                points: PyReadonlyArray2<'py, f64>,
                appearance: PyReadonlyArray2<'py, f64>,
                normalized: bool,
                method: &str,
            ) -> PyResult<Bound<'py, PyArray1<f64>>> {
                let m = EvalMethod::parse(method).map_err(value_error)?;
                let rows = rows_of(&points, Self::COLS, "points")?;
                let cols = appearance.shape()[1];
                let colours = rows_of(&appearance, cols, "appearance")?;
                let out = py
                    .detach(|| self.inner.evaluate_appearance(rows, colours, cols, m, normalized))
                    .map_err(value_error)?;
                Ok(PyArray1::from_vec(py, out))
            }

            fn __len__(&self) -> usize {
                self.inner.len()
            }

            /// Particle rows, shape (n, cols).
            #[getter]
            fn particles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
                to_2d(py, self.inner.rows(), Self::COLS)
            }

            /// Weights, summing to one.
            #[getter]
            fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.inner.weights())
            }

            #[getter]
            fn position_bandwidth(&self) -> f64 {
                self.inner.kernel().sigma_t
            }
            #[getter]
            fn orientation_bandwidth(&self) -> f64 {
                self.inner.kernel().sigma_r
            }
            #[getter]
            fn kappa(&self) -> f64 {
                self.inner.kernel().kappa
            }
            #[getter]
            fn cutoff(&self) -> f64 {
                self.inner.kernel().cutoff
            }
            #[getter]
            fn kernel(&self) -> &'static str {
                self.inner.kernel().kind.name()
            }
            #[getter]
            fn log_normalizer(&self) -> f64 {
                self.inner.kernel().ln_normalizer()
            }
            #[getter]
            fn truncation_bound(&self) -> f64 {
                self.inner.kernel().truncation_bound()
            }

            fn evaluate<'py>(
                &self,
                py: Python<'py>,
                points: PyReadonlyArray2<'py, f64>,
                normalized: bool,
                method: &str,
            ) -> PyResult<Bound<'py, PyArray1<f64>>> {
                let m = EvalMethod::parse(method).map_err(value_error)?;
                let rows = rows_of(&points, Self::COLS, "points")?;
                let out = py.detach(|| self.inner.evaluate(rows, m, normalized)).map_err(value_error)?;
                Ok(PyArray1::from_vec(py, out))
            }

            fn sample<'py>(&self, py: Python<'py>, n: usize, seed: u64) -> PyResult<Bound<'py, PyArray2<f64>>> {
                let out = py.detach(|| self.inner.sample(n, seed)).map_err(value_error)?;
                Ok(to_2d(py, out, Self::COLS))
            }

            fn resample(&self, py: Python<'_>, n: usize, seed: u64) -> PyResult<Self> {
                let inner = py.detach(|| self.inner.resample(n, seed)).map_err(value_error)?;
                Ok(Self { inner })
            }

            fn transformed(&self, py: Python<'_>, pose: PyReadonlyArray1<'_, f64>) -> PyResult<Self> {
                let p = pose_of(pose.as_slice().map_err(|_| PyValueError::new_err("pose must be contiguous"))?, "pose")?;
                Ok(Self { inner: py.detach(|| self.inner.transformed(&p)).map_err(value_error)? })
            }

            /// Same particles, new bandwidths / kernel.
            fn with_kernel(&self, position_bandwidth: f64, orientation_bandwidth: f64, kernel: &str, cutoff: f64) -> PyResult<Self> {
                let kind = KernelKind::parse(kernel).map_err(value_error)?;
                let k = Kernel::<$orient>::new(kind, position_bandwidth, orientation_bandwidth, cutoff).map_err(value_error)?;
                Ok(Self { inner: self.inner.with_kernel(k) })
            }

            fn integrate_product(&self, py: Python<'_>, other: &Self, n: usize, seed: u64, method: &str) -> PyResult<f64> {
                let m = EvalMethod::parse(method).map_err(value_error)?;
                py.detach(|| correlation::integrate_product(&self.inner, &other.inner, n, seed, m)).map_err(value_error)
            }

            fn cross_correlation<'py>(
                &self,
                py: Python<'py>,
                other: &Self,
                poses: PyReadonlyArray2<'py, f64>,
                n: usize,
                seed: u64,
                method: &str,
                normalized: bool,
            ) -> PyResult<Bound<'py, PyArray1<f64>>> {
                let m = EvalMethod::parse(method).map_err(value_error)?;
                let poses = poses_of(&poses, "poses")?;
                let out = py
                    .detach(|| correlation::cross_correlation(&self.inner, &other.inner, &poses, n, seed, m, normalized))
                    .map_err(value_error)?;
                Ok(PyArray1::from_vec(py, out))
            }

            fn sample_cross_correlation<'py>(&self, py: Python<'py>, other: &Self, n: usize, seed: u64) -> PyResult<Bound<'py, PyArray2<f64>>> {
                let poses = py
                    .detach(|| correlation::sample_cross_correlation(&self.inner, &other.inner, n, seed))
                    .map_err(value_error)?;
                let flat: Vec<f64> = poses.iter().flat_map(|p| p.to_array()).collect();
                Ok(to_2d(py, flat, 7))
            }
        }
    };
}

density_class!(SE3DensityCore, "SE3Density", core::Quaternion);
density_class!(R3S2DensityCore, "R3S2Density", core::Direction);

fn points_of(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Vec<[f64; 3]>> {
    Ok(rows_of(a, 3, what)?
        .chunks_exact(3)
        .map(|r| [r[0], r[1], r[2]])
        .collect())
}

/// Normals (axial) and curvature of points (n, 3) by PCA of their k nearest neighbours.
#[pyfunction]
fn estimate_normals<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f64>,
    k: usize,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
    let pts = points_of(&points, "points")?;
    let (normals, curv) = py
        .detach(|| core::normals::estimate_normals(&pts, k))
        .map_err(value_error)?;
    let flat: Vec<f64> = normals.iter().flatten().copied().collect();
    Ok((to_2d(py, flat, 3), PyArray1::from_vec(py, curv)))
}

/// Voxel cell label of each point (n,) and the number of cells.
#[pyfunction]
fn voxel_labels<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f64>,
    voxel: f64,
) -> PyResult<(Bound<'py, PyArray1<u32>>, usize)> {
    let pts = points_of(&points, "points")?;
    let (labels, n) = py
        .detach(|| core::normals::voxel_labels(&pts, voxel))
        .map_err(value_error)?;
    Ok((PyArray1::from_vec(py, labels), n))
}

/// Annealed MCMC pose search of `model` in `scene` (both R3S2Density); returns the chains'
/// (poses (c, 7), scores (c,), verification scores (c,), NaN when not verified) best first, and
/// the wall seconds of each stage [(name, seconds)].
#[pyfunction]
#[pyo3(signature = (model, scene, *, preset, seed, chains=None, steps=None, model_points=None, screen_points=None,
                    independent_fraction=None, temperature=None, anneal_fraction=None, local_position=None,
                    local_orientation=None, proposals=None, refine_steps=None, saturation=None, anchors=None, pool_size=None, viewpoint=None, free_space_weight=None, icp_iterations=None, verify=None, model_references=None, partners=None, rank_points=None,
                    fine_rank_points=None, verified_hypotheses=None, canonical_partner_sign=None))]
#[allow(clippy::too_many_arguments)]
fn estimate_pose<'py>(
    py: Python<'py>,
    model: &R3S2DensityCore,
    scene: &R3S2DensityCore,
    preset: &str,
    seed: u64,
    chains: Option<usize>,
    steps: Option<usize>,
    model_points: Option<usize>,
    screen_points: Option<usize>,
    independent_fraction: Option<f64>,
    temperature: Option<(f64, f64)>,
    anneal_fraction: Option<f64>,
    local_position: Option<(f64, f64)>,
    local_orientation: Option<(f64, f64)>,
    proposals: Option<&str>,
    refine_steps: Option<usize>,
    saturation: Option<f64>,
    anchors: Option<usize>,
    pool_size: Option<usize>,
    viewpoint: Option<[f64; 3]>,
    free_space_weight: Option<f64>,
    icp_iterations: Option<usize>,
    verify: Option<bool>,
    model_references: Option<usize>,
    partners: Option<usize>,
    rank_points: Option<usize>,
    fine_rank_points: Option<usize>,
    verified_hypotheses: Option<usize>,
    canonical_partner_sign: Option<bool>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Vec<(&'static str, f64)>,
)> {
    use core::pose::{PoseSearch, Proposals};
    let (m, s) = (&model.inner, &scene.inner);
    let diam = core::pose::diameter(m);
    let bw = s.kernel().sigma_t;
    let mut p = match preset {
        "reference" => PoseSearch::reference(m.len(), diam, bw, seed),
        "fast" => PoseSearch::fast(m.len(), diam, bw, seed),
        "thorough" => PoseSearch::thorough(m.len(), diam, bw, seed),
        other => {
            return Err(PyValueError::new_err(format!(
                "method must be \"fast\", \"thorough\" or \"reference\", got {other:?}"
            )))
        }
    };
    if let Some(v) = chains {
        p.chains = v;
    }
    if let Some(v) = steps {
        p.steps = v;
    }
    if let Some(v) = model_points {
        p.model_points = v;
    }
    if let Some(v) = screen_points {
        p.screen_points = v;
    }
    if let Some(v) = independent_fraction {
        p.independent_fraction = v;
    }
    if let Some(v) = temperature {
        p.temperature = v;
    }
    if let Some(v) = anneal_fraction {
        p.anneal_fraction = v;
    }
    if let Some(v) = local_position {
        p.local_position = v;
    }
    if let Some(v) = local_orientation {
        p.local_orientation = v;
    }
    if let Some(v) = refine_steps {
        p.refine_steps = v;
    }
    if let Some(v) = saturation {
        p.saturation = v;
    }
    if let Some(v) = anchors {
        p.anchors = v;
    }
    if let Some(v) = pool_size {
        p.pool_size = v;
    }
    if viewpoint.is_some() {
        p.viewpoint = viewpoint;
    }
    if let Some(v) = free_space_weight {
        p.free_space_weight = v;
    }
    if let Some(v) = icp_iterations {
        p.icp_iterations = v;
    }
    if let Some(v) = verify {
        p.verify = v;
    }
    if let Some(v) = model_references {
        p.model_references = v;
    }
    if let Some(v) = partners {
        p.partners = v;
    }
    if let Some(v) = rank_points {
        p.rank_points = v;
    }
    if let Some(v) = fine_rank_points {
        p.fine_rank_points = v;
    }
    if let Some(v) = verified_hypotheses {
        p.verified_hypotheses = v;
    }
    if let Some(v) = canonical_partner_sign {
        p.canonical_partner_sign = v;
    }
    if let Some(v) = proposals {
        p.proposals = match v {
            "single_point" => Proposals::SinglePoint,
            "point_pairs" => Proposals::PointPairs,
            other => {
                return Err(PyValueError::new_err(format!(
                    "proposals must be \"single_point\" or \"point_pairs\", got {other:?}"
                )))
            }
        };
    }
    let est = py
        .detach(|| core::pose::estimate_pose(m, s, &p))
        .map_err(value_error)?;
    let poses: Vec<f64> = est.chains.iter().flat_map(|c| c.pose.to_array()).collect();
    let scores: Vec<f64> = est.chains.iter().map(|c| c.score).collect();
    let verification: Vec<f64> = est
        .chains
        .iter()
        .map(|c| c.verification.unwrap_or(f64::NAN))
        .collect();
    Ok((
        to_2d(py, poses, 7),
        PyArray1::from_vec(py, scores),
        PyArray1::from_vec(py, verification),
        est.seconds.named().to_vec(),
    ))
}

/// Segment-coverage verification scores `V` of poses (m, 7) of `model` in `scene`
/// (graspdens_core::verify), with the scene's segment labels (n,).
#[pyfunction]
fn pose_verification<'py>(
    py: Python<'py>,
    model: &R3S2DensityCore,
    scene: &R3S2DensityCore,
    poses: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<u32>>)> {
    let poses = poses_of(&poses, "poses")?;
    let (m, s) = (&model.inner, &scene.inner);
    let all: Vec<u32> = (0..m.len() as u32).collect();
    let (scores, labels) = py
        .detach(|| {
            use rayon::prelude::*;
            let k = s.kernel();
            let segs = core::verify::SceneSegments::build(
                s,
                core::verify::VerifyParams::for_bandwidths(k.sigma_t, k.sigma_r),
            )?;
            let scores: Vec<f64> = core::parallel::install(|| {
                poses
                    .par_iter()
                    .map_init(core::verify::VerifyScratch::default, |counts, x| {
                        segs.score(m, x, &all, counts)
                    })
                    .collect()
            });
            Ok::<_, core::InvalidInput>((scores, segs.labels()))
        })
        .map_err(value_error)?;
    Ok((
        PyArray1::from_vec(py, scores),
        PyArray1::from_vec(py, labels),
    ))
}

/// Pose scores of poses (m, 7): mean scene density at the moved model particles
/// (`saturation = 0`), or the supported fraction of model particles (`saturation > 0`).
#[pyfunction]
fn pose_scores<'py>(
    py: Python<'py>,
    model: &R3S2DensityCore,
    scene: &R3S2DensityCore,
    poses: PyReadonlyArray2<'py, f64>,
    saturation: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    if !(saturation.is_finite() && saturation >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "saturation must be >= 0, got {saturation}"
        )));
    }
    let poses = poses_of(&poses, "poses")?;
    let (m, s) = (&model.inner, &scene.inner);
    let all: Vec<u32> = (0..m.len() as u32).collect();
    let out: Vec<f64> = py.detach(|| {
        use rayon::prelude::*;
        let scoring = core::pose::Scoring::robust(s, saturation);
        core::parallel::install(|| {
            poses
                .par_iter()
                .map(|x| core::pose::score(m, s, x, &all, &scoring))
                .collect()
        })
    });
    Ok(PyArray1::from_vec(py, out))
}

/// Point-pair-vote pose hypotheses from scene reference points: (anchors (k,), poses (k, 7), votes (k,)).
#[pyfunction]
fn vote_hypotheses<'py>(
    py: Python<'py>,
    model: &R3S2DensityCore,
    scene: &R3S2DensityCore,
    anchors: Vec<usize>,
    seed: u64,
) -> PyResult<(Vec<usize>, Bound<'py, PyArray2<f64>>, Vec<u16>)> {
    let hyps = py
        .detach(|| core::pose::vote_hypotheses(&model.inner, &scene.inner, &anchors, seed))
        .map_err(value_error)?;
    let poses: Vec<f64> = hyps.iter().flat_map(|h| h.1.to_array()).collect();
    Ok((
        hyps.iter().map(|h| h.0).collect(),
        to_2d(py, poses, 7),
        hyps.iter().map(|h| h.2).collect(),
    ))
}

/// Use `n` worker threads for parallel work (0: one per core).
#[pyfunction]
fn set_num_threads(n: usize) -> PyResult<()> {
    core::parallel::set_num_threads(n).map_err(value_error)
}

/// Number of worker threads parallel work uses.
#[pyfunction]
fn num_threads() -> usize {
    core::parallel::num_threads()
}

/// `I₁(x) e^{−x}` (exposed for tests against an independent implementation).
#[pyfunction]
fn bessel_i1e(x: f64) -> PyResult<f64> {
    if !(x.is_finite() && x >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "bessel_i1e needs a finite x >= 0, got {x}"
        )));
    }
    Ok(core::special::bessel_i1e(x))
}

/// vMF concentration for a bandwidth angle on S³ (`"quaternion"`) or S² (`"direction"`).
#[pyfunction]
fn kappa_from_angle(space: &str, angle: f64) -> PyResult<f64> {
    if !(angle.is_finite() && angle > 0.0) {
        return Err(PyValueError::new_err(format!(
            "angle must be positive, got {angle}"
        )));
    }
    match space {
        "quaternion" => Ok(core::Quaternion::kappa_from_angle(angle)),
        "direction" => Ok(core::Direction::kappa_from_angle(angle)),
        other => Err(PyValueError::new_err(format!(
            "space must be \"quaternion\" or \"direction\", got {other:?}"
        ))),
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SE3DensityCore>()?;
    m.add_class::<R3S2DensityCore>()?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(bessel_i1e, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_normals, m)?)?;
    m.add_function(wrap_pyfunction!(voxel_labels, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_pose, m)?)?;
    m.add_function(wrap_pyfunction!(pose_verification, m)?)?;
    m.add_function(wrap_pyfunction!(pose_scores, m)?)?;
    m.add_function(wrap_pyfunction!(vote_hypotheses, m)?)?;
    m.add_function(wrap_pyfunction!(kappa_from_angle, m)?)?;
    m.add("DEFAULT_CUTOFF", core::kernel::DEFAULT_CUTOFF)?;
    m.add(
        "AUTO_TREE_MIN_PARTICLES",
        core::density::AUTO_TREE_MIN_PARTICLES,
    )?;
    m.add("MAX_ROWS", core::limits::MAX_ROWS)?;
    m.add("MAX_BYTES", core::limits::MAX_BYTES)?;
    m.add(
        "POSITION_BANDWIDTH_RANGE",
        core::limits::POSITION_BANDWIDTH_RANGE,
    )?;
    m.add(
        "ORIENTATION_BANDWIDTH_RANGE",
        core::limits::ORIENTATION_BANDWIDTH_RANGE,
    )?;
    m.add(
        "APPEARANCE_BANDWIDTH_RANGE",
        core::limits::APPEARANCE_BANDWIDTH_RANGE,
    )?;
    let limits = pyo3::types::PyDict::new(m.py());
    for (name, lo, hi) in core::pose::COUNT_LIMITS {
        limits.set_item(name, (lo, hi))?;
    }
    m.add("POSE_COUNT_LIMITS", limits)?;
    m.add("MIN_MODEL_PARTICLES", core::pose::MIN_MODEL_PARTICLES)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
