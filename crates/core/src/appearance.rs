//! Colour appearance of visual-model particles (thesis Chapter 3, Figure 3.2: an edge
//! descriptor bears the colours found on both sides of the edge).
//!
//! Each particle may carry a colour pair `(c₁, c₂) ∈ [0,1]³ × [0,1]³` (RGB, 1 = full
//! intensity): the colours on the two sides of an edge, or one surface colour stored as
//! `c₁ = c₂`. Between a particle `(c₁, c₂)` and a query `(c₁', c₂')` the appearance factor is
//!
//! ```text
//! A = exp(−d² / (2σ_c²)),
//! d² = min(|c₁ − c₁'|² + |c₂ − c₂'|²,  |c₁ − c₂'|² + |c₂ − c₁'|²),
//! ```
//!
//! `σ_c` the appearance bandwidth in the same RGB units. The minimum over the two pairings is
//! there because an edge direction is axial: nothing orders its sides, so the particle and the
//! query may list them either way. For surface points (`c₁ = c₂`, `c₁' = c₂'`) both pairings
//! agree and `A = exp(−|c − c'|² / σ_c²)`.
//!
//! **Normalisation.** `A` is an *unnormalised* factor, `A ≤ 1` with `A = 1` when the colours
//! agree, multiplying the geometric kernel: `K_c(x, c; x̂ᵢ, ĉᵢ) = K(x; x̂ᵢ) · A(c, ĉᵢ)`. The
//! density stays a density over R³×S² (the geometric normalising constant is unchanged) and
//! reduces to the colour-blind one when the query colour equals every particle's; it is not a
//! density over colour space. This keeps scores of coloured and colour-blind models on one
//! scale: colour can only take support away from particles whose colour disagrees.

/// A colour pair `[r₁ g₁ b₁ r₂ g₂ b₂]`, each in `[0, 1]`.
pub type ColourPair = [f64; 6];

/// Squared colour distance `d²` between two pairs: the better of the two side pairings.
#[inline(always)]
pub fn distance2(a: &ColourPair, b: &ColourPair) -> f64 {
    let mut same = 0.0;
    let mut swapped = 0.0;
    for k in 0..3 {
        same += (a[k] - b[k]).powi(2) + (a[k + 3] - b[k + 3]).powi(2);
        swapped += (a[k] - b[k + 3]).powi(2) + (a[k + 3] - b[k]).powi(2);
    }
    same.min(swapped)
}

/// The colour column of a density: one pair per particle and the bandwidth `σ_c`.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    colours: Vec<ColourPair>,
    sigma_c: f64,
    inv_two_sigma2: f64,
}

impl Appearance {
    /// Validate colour pairs (every component finite and in `[0, 1]`) and `σ_c` (finite, `> 0`,
    /// RGB units).
    pub fn new(colours: Vec<ColourPair>, sigma_c: f64) -> crate::Result<Appearance> {
        crate::limits::check_bandwidth(
            sigma_c,
            crate::limits::APPEARANCE_BANDWIDTH_RANGE,
            "appearance_bandwidth",
            "RGB units (colours in [0, 1])",
        )?;
        for (i, c) in colours.iter().enumerate() {
            check_pair(c, &|| format!("appearance[{i}]"))?;
        }
        Ok(Appearance {
            colours,
            sigma_c,
            inv_two_sigma2: 0.5 / (sigma_c * sigma_c),
        })
    }

    /// From row-major rows of 3 (one surface colour, stored as `c₁ = c₂`) or 6 numbers per
    /// particle.
    pub fn from_rows(rows: &[f64], cols: usize, sigma_c: f64) -> crate::Result<Appearance> {
        Appearance::new(pairs_from_rows(rows, cols, "appearance")?, sigma_c)
    }

    pub fn len(&self) -> usize {
        self.colours.len()
    }
    pub fn is_empty(&self) -> bool {
        self.colours.is_empty()
    }
    /// Bandwidth `σ_c`, RGB units.
    pub fn sigma_c(&self) -> f64 {
        self.sigma_c
    }
    pub fn colours(&self) -> &[ColourPair] {
        &self.colours
    }
    #[inline(always)]
    pub fn colour(&self, i: usize) -> &ColourPair {
        &self.colours[i]
    }

    /// The exponent `−d²/(2σ_c²)` of the factor between pairs `a` and `b` (≤ 0).
    #[inline(always)]
    pub fn exponent(&self, a: &ColourPair, b: &ColourPair) -> f64 {
        -distance2(a, b) * self.inv_two_sigma2
    }

    /// The factor `A = exp(−d²/(2σ_c²)) ∈ (0, 1]` between pairs `a` and `b`.
    #[inline(always)]
    pub fn factor(&self, a: &ColourPair, b: &ColourPair) -> f64 {
        self.exponent(a, b).exp()
    }

    /// The same colours picked by index (resampling), same bandwidth.
    pub(crate) fn select(&self, idx: impl Iterator<Item = usize>) -> Appearance {
        Appearance {
            colours: idx.map(|i| self.colours[i]).collect(),
            sigma_c: self.sigma_c,
            inv_two_sigma2: self.inv_two_sigma2,
        }
    }
}

/// Validate one colour pair; `what` names it in the error.
pub fn check_pair(c: &ColourPair, what: &dyn Fn() -> String) -> crate::Result<()> {
    if let Some(k) = c.iter().position(|v| !v.is_finite()) {
        return Err(crate::invalid!(
            "{} has a non-finite colour component ({}); colours are RGB in [0, 1]",
            what(),
            c[k]
        ));
    }
    if let Some(k) = c.iter().position(|v| !(0.0..=1.0).contains(v)) {
        return Err(crate::invalid!(
            "{} has a colour component {} outside [0, 1] (RGB in [0, 1]; divide 8-bit colours by 255)",
            what(),
            c[k]
        ));
    }
    Ok(())
}

/// Colour pairs from row-major rows of `cols` = 3 (`c₁ = c₂`) or 6 numbers, validated.
pub fn pairs_from_rows(rows: &[f64], cols: usize, what: &str) -> crate::Result<Vec<ColourPair>> {
    if cols != 3 && cols != 6 {
        return Err(crate::invalid!(
            "{what} must have 3 (one RGB colour) or 6 (two RGB colours) columns, got {cols}"
        ));
    }
    if rows.len() % cols != 0 {
        return Err(crate::invalid!("{what} must have {cols} numbers per row"));
    }
    rows.chunks_exact(cols)
        .enumerate()
        .map(|(i, r)| {
            let c = if cols == 3 {
                [r[0], r[1], r[2], r[0], r[1], r[2]]
            } else {
                [r[0], r[1], r[2], r[3], r[4], r[5]]
            };
            check_pair(&c, &|| format!("{what}[{i}]"))?;
            Ok(c)
        })
        .collect()
}
