//! # graspdens-core
//!
//! The mathematics of R. Detry's *Learning of multi-dimensional, multi-modal features for robotic
//! grasping* (2010), Chapters 2–5, in pure Rust: nonparametric densities on SE(3) and R³×S² with
//! Gaussian × antipodal von Mises–Fisher kernels, their evaluation (linear and kd-tree with
//! truncated kernels), sampling, resampling, Monte Carlo integration and cross-correlation.
//!
//! Conventions (one for the whole project): metres and radians; unit quaternions `(w, x, y, z)`;
//! a pose `(t, q)` maps local points to the parent frame, `p_parent = R(q) p_local + t`.
//! Nothing here knows about Python; every public operation validates its input and returns
//! [`InvalidInput`] with a precise message instead of panicking.

#[macro_use]
pub mod error;
pub mod alias;
pub mod appearance;
pub mod cell_grid;
pub mod correlation;
pub mod density;
pub mod icp;
pub mod kdtree;
pub mod kernel;
pub mod limits;
pub mod manifold;
pub mod normals;
pub mod parallel;
pub mod pose;
pub mod ppf;
pub mod rng;
pub mod rotation;
pub mod special;
mod narrow_filter;
mod truncated_sum;
pub mod verify;
pub mod visibility;

pub use appearance::Appearance;
pub use density::{Density, EvalMethod, R3S2Density, SE3Density};
pub use error::{InvalidInput, Result};
pub use kernel::{Kernel, KernelKind};
pub use manifold::{Direction, Orientation, Quaternion};
pub use rotation::Pose;
