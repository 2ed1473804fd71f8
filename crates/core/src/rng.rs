//! Seeded random streams: xoshiro256++ seeded through SplitMix64.
//!
//! Why our own generator: results must be identical for a seed on every platform, every thread
//! count and every release of the project. Work is cut into fixed-size chunks and chunk `k` draws
//! from stream `(seed, k)`, so the split of chunks among threads cannot change any number.

/// SplitMix64 step (Steele, Lea & Flood 2014): a bijective mixer used to expand seeds.
#[inline]
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Right edge `R` of the ziggurat's base layer and the common area `V` of its 128 layers
/// (Marsaglia & Tsang 2000, for the unnormalised density `f(x) = e^{−x²/2}`).
const ZIGGURAT_R: f64 = 3.442619855899;
const ZIGGURAT_V: f64 = 9.91256303526217e-3;
const ZIGGURAT_LAYERS: usize = 128;

/// Layer edges `x[0] = V/f(R) > x[1] = R > … > x[128] = 0` and `f[k] = f(x[k])` (`f[0] = 0`:
/// the base layer is the rectangle under `f(R)` plus the tail, together of area `V`). Layer `k`
/// spans `[0, x[k]] × [f[k], f[k+1]]`, every layer of area `V`; a point `u·x[k]` below `x[k+1]`
/// lies under the curve whatever its height.
struct Ziggurat {
    x: [f64; ZIGGURAT_LAYERS + 1],
    f: [f64; ZIGGURAT_LAYERS + 1],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLE: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut z = Ziggurat {
            x: [0.0; ZIGGURAT_LAYERS + 1],
            f: [0.0; ZIGGURAT_LAYERS + 1],
        };
        z.x[0] = ZIGGURAT_V / f(ZIGGURAT_R);
        z.x[1] = ZIGGURAT_R;
        // Each layer has area V: x[k+1] = f⁻¹(f(x[k]) + V/x[k]); the last edge is 0 exactly.
        for k in 1..ZIGGURAT_LAYERS - 1 {
            z.x[k + 1] = (-2.0 * (f(z.x[k]) + ZIGGURAT_V / z.x[k]).ln()).sqrt();
        }
        z.x[ZIGGURAT_LAYERS] = 0.0;
        for k in 1..=ZIGGURAT_LAYERS {
            z.f[k] = f(z.x[k]);
        }
        z
    })
}

/// The ziggurat's table, fetched once for a run of normal variates (the `OnceLock` behind
/// [`Rng::normal`] costs a load and a branch per variate otherwise).
#[derive(Clone, Copy)]
pub struct Normals(&'static Ziggurat);

impl Normals {
    /// The (lazily built) table.
    #[inline]
    pub fn table() -> Normals {
        Normals(ziggurat())
    }

    /// Standard normal variate by Marsaglia & Tsang's (2000) ziggurat with 128 layers: one
    /// 64-bit draw gives the layer (7 bits), the sign (1 bit) and the abscissa (53 bits); 98.8 %
    /// of draws stop there, with one multiplication and one comparison — no logarithm, square
    /// root or division (the polar method it replaced spent one of each per pair of variates).
    #[inline(always)]
    pub fn draw(self, rng: &mut Rng) -> f64 {
        let bits = rng.next_u64();
        let layer = (bits & 127) as usize;
        let x = (bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64) * self.0.x[layer];
        let sign = if bits & 128 == 0 { 1.0 } else { -1.0 };
        if x < self.0.x[layer + 1] {
            return sign * x; // inside the rectangle wholly under the curve
        }
        self.edge(rng, layer, x, sign)
    }

    /// The 1.2 % of proposals outside their layer's inner rectangle: the base layer's tail or a
    /// wedge (kept out of line, so that the common path above inlines into its callers).
    #[cold]
    #[inline(never)]
    fn edge(self, rng: &mut Rng, layer: usize, x: f64, sign: f64) -> f64 {
        let z = self.0;
        if layer == 0 {
            // The tail beyond R (Marsaglia 1964): R + a with a ~ Exp(R) accepted w.p. e^{−a²/2}.
            loop {
                let a = -rng.uniform_open0().ln() / ZIGGURAT_R;
                let b = -rng.uniform_open0().ln();
                if 2.0 * b > a * a {
                    return sign * (ZIGGURAT_R + a);
                }
            }
        }
        // The wedge between the curve and the rectangle's inner part.
        let y = z.f[layer] + rng.uniform() * (z.f[layer + 1] - z.f[layer]);
        if y < (-0.5 * x * x).exp() {
            return sign * x;
        }
        self.draw(rng) // rejected: a fresh proposal
    }
}

/// xoshiro256++ (Blackman & Vigna 2019): fast, 256-bit state, passes BigCrush.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// Generator of stream `stream` of seed `seed`; distinct `(seed, stream)` pairs give
    /// statistically independent sequences.
    pub fn stream(seed: u64, stream: u64) -> Rng {
        let mut sm = seed;
        let a = splitmix64(&mut sm);
        let mut sm2 = stream ^ 0xD1B5_4A32_D192_ED03;
        let b = splitmix64(&mut sm2);
        let mut st = a ^ b.rotate_left(17);
        let s = [
            splitmix64(&mut st),
            splitmix64(&mut st),
            splitmix64(&mut st),
            splitmix64(&mut st),
        ];
        Rng { s }
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = (self.s[0].wrapping_add(self.s[3]))
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `(0, 1]`, safe to take the logarithm of.
    #[inline]
    pub fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform integer in `[0, n)` (Lemire's multiply-shift; bias below 2⁻⁶⁴·n, negligible).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Standard normal variate (see [`Normals::draw`]); callers drawing many fetch the table
    /// once with [`Normals::table`].
    #[inline]
    pub fn normal(&mut self) -> f64 {
        Normals::table().draw(self)
    }

    /// A random sign, ±1.
    #[inline]
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() >> 63 == 0 {
            1.0
        } else {
            -1.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(7, 0).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::stream(7, 0).next_u64(), Rng::stream(7, 1).next_u64());
        assert_ne!(Rng::stream(7, 0).next_u64(), Rng::stream(8, 0).next_u64());
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::stream(1, 2);
        let n = 200_000;
        let (mut su, mut sz, mut szz) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            su += r.uniform();
            let z = r.normal();
            sz += z;
            szz += z * z;
        }
        let nf = n as f64;
        // Standard errors: uniform mean 0.289/√n, normal mean 1/√n, normal variance √2/√n.
        assert!((su / nf - 0.5).abs() < 5.0 * 0.289 / nf.sqrt());
        assert!((sz / nf).abs() < 5.0 / nf.sqrt());
        assert!((szz / nf - 1.0).abs() < 5.0 * 2f64.sqrt() / nf.sqrt());
    }

    /// The ziggurat's layers close (the top layer has area V too) and its variates follow Φ:
    /// binned frequencies within 5 standard errors, tails included.
    #[test]
    fn ziggurat_variates_follow_the_normal_law() {
        let z = ziggurat();
        let top = z.x[ZIGGURAT_LAYERS - 1] * (1.0 - z.f[ZIGGURAT_LAYERS - 1]);
        assert!((top - ZIGGURAT_V).abs() < 1e-6 * ZIGGURAT_V, "{top}");
        let mut r = Rng::stream(4, 1);
        let n = 1_000_000;
        let edges = [-4.0, -3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 3.0, 4.0];
        let mut counts = vec![0usize; edges.len() + 1];
        for _ in 0..n {
            let x = r.normal();
            counts[edges.partition_point(|&e| e <= x)] += 1;
        }
        // Φ by composite Simpson from −12 (error far below the bins' standard errors).
        let phi = |x: f64| {
            let (a, m) = (-12.0, 20_000);
            let h = (x - a) / m as f64;
            let f = |t: f64| (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let inner: f64 = (1..m)
                .map(|i| f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 })
                .sum();
            (f(a) + f(x) + inner) * h / 3.0
        };
        for (b, &c) in counts.iter().enumerate() {
            let lo = if b == 0 { 0.0 } else { phi(edges[b - 1]) };
            let hi = if b == edges.len() { 1.0 } else { phi(edges[b]) };
            let p = hi - lo;
            let se = (n as f64 * p * (1.0 - p)).sqrt();
            assert!((c as f64 - n as f64 * p).abs() < 5.0 * se + 1.0, "bin {b}: {c} vs {}", n as f64 * p);
        }
    }

    #[test]
    fn below_is_in_range_and_uniform() {
        let mut r = Rng::stream(3, 0);
        let mut counts = [0usize; 5];
        for _ in 0..50_000 {
            counts[r.below(5)] += 1;
        }
        for c in counts {
            assert!((c as f64 - 10_000.0).abs() < 5.0 * (10_000.0f64 * 0.8).sqrt());
        }
    }
}
