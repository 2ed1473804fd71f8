//! Pose scores: the (robust) cross-correlation of a posed model with the scene density.

use crate::density::{EvalMethod, R3S2Density};
use crate::manifold::{Direction, Orientation};
use crate::rotation::{Pose, Vec3};
use crate::visibility::{FreeSpace, Seen};

/// How a model particle's scene density becomes its contribution to a pose score.
#[derive(Debug, Clone)]
pub struct Scoring {
    /// `0`: the plain density (Eq. 2.25); else contributions `min(s/s_sat, 1)`.
    pub s_sat: f64,
    /// Free-space evidence of the view and the penalty per violating particle.
    pub free_space: Option<std::sync::Arc<FreeSpace>>,
    pub free_space_weight: f64,
}

impl Scoring {
    /// Plain cross-correlation.
    pub const PLAIN: Scoring = Scoring {
        s_sat: 0.0,
        free_space: None,
        free_space_weight: 0.0,
    };

    /// Robust scoring with `s_sat = fraction × median` of the scene density at (up to 512 of)
    /// its own particles: the level a model particle lying on a seen surface reaches. Saturation
    /// turns the score into the fraction of model particles the scene supports, so dense clutter
    /// (a table near the camera) cannot outweigh a partly visible object. `fraction = 0`: plain.
    pub fn robust(scene: &R3S2Density, fraction: f64) -> Scoring {
        if fraction <= 0.0 {
            return Scoring::PLAIN;
        }
        let (sp, so) = (scene.positions(), scene.orientations());
        let stride = (sp.len() / 512).max(1);
        let mut v: Vec<f64> = (0..sp.len())
            .step_by(stride)
            .map(|i| scene.value_at(&sp[i], &so[i], EvalMethod::Tree))
            .collect();
        v.sort_by(f64::total_cmp);
        let median = v[v.len() / 2];
        Scoring {
            s_sat: if median > 0.0 { fraction * median } else { 0.0 },
            ..Scoring::PLAIN
        }
    }

    /// The same scoring, each particle in space the sensor saw empty costing `weight`.
    pub fn with_free_space(self, free_space: Option<FreeSpace>, weight: f64) -> Scoring {
        Scoring {
            free_space: free_space.map(std::sync::Arc::new),
            free_space_weight: weight,
            ..self
        }
    }

    /// Contribution of one moved model particle at `x` with scene density `v`: its (saturated)
    /// density, minus the penalty where a view says the space is empty.
    #[inline]
    fn contribution(&self, v: f64, x: &Vec3) -> f64 {
        let c = if self.s_sat > 0.0 {
            (v / self.s_sat).min(1.0)
        } else {
            v
        };
        match &self.free_space {
            Some(fs) if fs.classify(x) == Seen::Free => c - self.free_space_weight,
            _ => c,
        }
    }
}

/// Score of pose `x` over the model particles `idx`: their mean contribution — with
/// [`Scoring::PLAIN`], the Monte Carlo cross-correlation of Eq. 2.25 with the model particles
/// as draws (unnormalised scene density).
pub fn score(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: &Scoring,
) -> f64 {
    mean(partial_sum(model, scene, x, idx, scoring), idx.len())
}

/// Summed contributions of the model particles `idx` moved by `x`.
#[inline]
pub(super) fn partial_sum(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: &Scoring,
) -> f64 {
    let (mp, mo) = (model.positions(), model.orientations());
    // Colours count only when both sides have them (a model particle's pair against the scene's).
    let colours = model.appearance().filter(|_| scene.appearance().is_some());
    idx.iter()
        .map(|&i| {
            let i = i as usize;
            let p = x.apply(&mp[i]);
            let o = Direction::transform(x, &mo[i]);
            let v = match colours {
                Some(a) => scene.value_at_appearance(&p, &o, a.colour(i), EvalMethod::Tree),
                None => scene.value_at(&p, &o, EvalMethod::Tree),
            };
            scoring.contribution(v, &p)
        })
        .sum()
}

#[inline]
pub(super) fn mean(sum: f64, n: usize) -> f64 {
    sum / n.max(1) as f64
}
