//! Fuzzy basis functions (eqs. 3–6, 11, 32–39): membership functions, product
//! inference and the normalised basis vector of the centre-average defuzzifier.
//!
//! A rule base is data ([`BasisSpec`], read from TOML) compiled once into a
//! [`FuzzyBasis`] of fixed capacity, so evaluating it in the tick touches no heap.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// Most terms one input variable may have.
pub const MAX_TERMS: usize = 9;
/// Most input variables one rule base may have.
pub const MAX_INPUTS: usize = 2;
/// Most rules one rule base may have: the length of every basis and parameter vector.
pub const MAX_RULES: usize = 49;

/// A basis vector ξ or φ; entries past the rule count are zero.
pub type Basis = SVector<f64, MAX_RULES>;

/// Below this the plain sum of rule strengths is treated as underflowed (the printed
/// normalisation is 0/0 there) and the log-domain (softmax) path is taken instead.
const SUM_UNDERFLOW: f64 = 1e-300;

/// One membership function μ(x) ∈ [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    tag = "shape",
    rename_all = "kebab-case",
    rename_all_fields = "kebab-case",
    deny_unknown_fields
)]
pub enum Membership {
    /// μ = exp(−((x − center)/width)²), the paper's Gaussian (eq. 32).
    Gaussian { center: f64, width: f64 },
    /// μ = 1/(1 + exp(−slope·(x − center))): rises with x for slope > 0, falls for slope < 0.
    Sigmoid { center: f64, slope: f64 },
    /// 0 at `left` and `right`, 1 at `peak`, linear between.
    Triangular { left: f64, peak: f64, right: f64 },
    /// 0 at `left` and `right`, 1 on [`left-top`, `right-top`], linear between.
    Trapezoidal {
        left: f64,
        left_top: f64,
        right_top: f64,
        right: f64,
    },
}

/// ln(1 + e^z) without overflow.
fn softplus(z: f64) -> f64 {
    if z > 0.0 {
        z + (-z).exp().ln_1p()
    } else {
        z.exp().ln_1p()
    }
}

fn ramp(x: f64, zero_at: f64, one_at: f64) -> f64 {
    ((x - zero_at) / (one_at - zero_at)).clamp(0.0, 1.0)
}

impl Membership {
    /// μ(x), computed as the paper and the book print it.
    pub fn value(&self, x: f64) -> f64 {
        match *self {
            Membership::Gaussian { center, width } => {
                let z = (x - center) / width;
                (-(z * z)).exp()
            }
            Membership::Sigmoid { center, slope } => 1.0 / (1.0 + (-slope * (x - center)).exp()),
            Membership::Triangular { left, peak, right } => {
                if x <= peak {
                    ramp(x, left, peak)
                } else {
                    ramp(x, right, peak)
                }
            }
            Membership::Trapezoidal {
                left,
                left_top,
                right_top,
                right,
            } => {
                if x < left_top {
                    ramp(x, left, left_top)
                } else if x > right_top {
                    ramp(x, right, right_top)
                } else {
                    1.0
                }
            }
        }
    }

    /// ln μ(x), finite wherever μ > 0 even when μ itself underflows.
    pub fn log_value(&self, x: f64) -> f64 {
        match *self {
            Membership::Gaussian { center, width } => {
                let z = (x - center) / width;
                -(z * z)
            }
            Membership::Sigmoid { center, slope } => -softplus(-slope * (x - center)),
            Membership::Triangular { .. } | Membership::Trapezoidal { .. } => self.value(x).ln(),
        }
    }

    /// Checks the parameters; `Err` says what is allowed.
    pub fn check(&self) -> Result<(), String> {
        let finite = |v: &[f64]| v.iter().all(|p| p.is_finite());
        match *self {
            Membership::Gaussian { center, width } => {
                if !finite(&[center, width]) || width <= 0.0 {
                    return Err(format!("a gaussian needs a finite center and a width > 0 (got center {center}, width {width})"));
                }
            }
            Membership::Sigmoid { center, slope } => {
                if !finite(&[center, slope]) || slope == 0.0 {
                    return Err(format!("a sigmoid needs a finite center and a non-zero slope (got center {center}, slope {slope})"));
                }
            }
            Membership::Triangular { left, peak, right } => {
                if !(finite(&[left, peak, right]) && left < peak && peak < right) {
                    return Err(format!(
                        "a triangle needs finite left < peak < right (got {left}, {peak}, {right})"
                    ));
                }
            }
            Membership::Trapezoidal {
                left,
                left_top,
                right_top,
                right,
            } => {
                let ordered = left < left_top && left_top <= right_top && right_top < right;
                if !(finite(&[left, left_top, right_top, right]) && ordered) {
                    return Err(format!(
                        "a trapezoid needs finite left < left-top <= right-top < right (got {left}, {left_top}, {right_top}, {right})"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A named term of an input variable.
/// (Unknown keys are refused by the flattened [`Membership`].)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Term {
    pub name: String,
    #[serde(flatten)]
    pub membership: Membership,
}

/// An input variable and its terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Input {
    pub name: String,
    pub terms: Vec<Term>,
}

impl Default for BasisSpec {
    fn default() -> Self {
        Self {
            inputs: Vec::new(),
            rules: Rules::Grid("grid".into()),
        }
    }
}

/// Which rules a rule base has.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Rules {
    /// `"grid"`: every combination of terms, rule index 5·i + j for two inputs (first input outer).
    Grid(String),
    /// One list of term names per rule, one name per input, in input order.
    List(Vec<Vec<String>>),
}

/// A rule base as written in the configuration.
///
/// A configuration layer may name only `rules` or only `inputs`; the other is kept from
/// the layer below.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BasisSpec {
    pub inputs: Vec<Input>,
    pub rules: Rules,
}

/// Why a rule base cannot be compiled; `at` is the key path below the basis.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{at}: {message}")]
pub struct BasisError {
    pub at: String,
    pub message: String,
}

/// How the rule strengths are normalised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Normalisation {
    /// Σ strengths in the denominator, as printed; where that sum underflows, the same
    /// value computed in the log domain (a softmax), so it is defined for every finite input.
    Exact,
    /// The book's code: strength / (Σ strengths + offset).
    Offset(f64),
}

/// What one evaluation noticed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BasisEval {
    /// The plain sum of strengths underflowed: the printed formula is 0/0 here.
    pub underflow: bool,
}

/// A compiled rule base: fixed capacity, evaluation without heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FuzzyBasis {
    inputs: usize,
    terms: [usize; MAX_INPUTS],
    memberships: [[Membership; MAX_TERMS]; MAX_INPUTS],
    rules: usize,
    antecedents: [[u8; MAX_INPUTS]; MAX_RULES],
    /// The fast path, when the rule base has its shape (see [`GaussianGrid`]).
    grid: Option<GaussianGrid>,
    /// One input, rule r = term r ([`EvaluationPath::OneInput`]).
    one_input: bool,
    /// On that path, sigmoids of one steepness a = |slope| share one `exp`.
    shared_sigmoids: Option<SharedSigmoids>,
}

/// Sigmoid terms of one input that share one steepness a: 1/(1 + e^(−slope·(x − c))) is
/// 1/(1 + K·E) with E = e^(a·x) for a falling term (slope = −a) and 1/(1 + K/E) for a
/// rising one, K = e^(slope·c) fixed when the rule base is compiled: one `exp` for all of
/// them (the paper's φ: NB and PB).
#[derive(Clone, Copy, Debug, PartialEq)]
struct SharedSigmoids {
    steepness: f64,
    /// Per term: 0 not one of them, −1 falling (K·E), +1 rising (K/E).
    direction: [i8; MAX_TERMS],
    factor: [f64; MAX_TERMS],
}

impl SharedSigmoids {
    /// Where two or more sigmoids of `memberships` have one steepness, with K a normal
    /// number well away from overflow.
    fn detect(memberships: &[Membership]) -> Option<SharedSigmoids> {
        let mut shared = SharedSigmoids {
            steepness: 0.0,
            direction: [0; MAX_TERMS],
            factor: [0.0; MAX_TERMS],
        };
        let mut count = 0;
        for (t, m) in memberships.iter().enumerate() {
            let Membership::Sigmoid { center, slope } = *m else {
                continue;
            };
            let a = slope.abs();
            if count == 0 {
                shared.steepness = a;
            } else if a != shared.steepness {
                return None;
            }
            let exponent = slope * center;
            if !(a > 0.0 && exponent.abs() <= 300.0) {
                return None;
            }
            shared.direction[t] = if slope < 0.0 { -1 } else { 1 };
            shared.factor[t] = exponent.exp();
            count += 1;
        }
        (count >= 2).then_some(shared)
    }
}

/// How [`FuzzyBasis::evaluate`] computes a rule base, chosen once when it is compiled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EvaluationPath {
    /// Every rule of the grid over Gaussian terms, equally spaced with one width on each
    /// input: two `exp` per input and a recurrence, then the outer product of the
    /// memberships (the paper's ξ, and liu's).
    GaussianGrid,
    /// One input and one rule per term, in the terms' order (the paper's φ, and liu's):
    /// the memberships are the rule strengths, normalised by one reciprocal of their sum.
    OneInput,
    /// Any other rule base: each membership on its own, each rule's product from its
    /// antecedents.
    General,
}

/// Largest spacing between neighbouring centres, in widths, the fast path takes: the
/// ratio of two neighbours' memberships then stays a normal number (e^(−2·δ²) ≥ e^(−72)).
const GRID_MAX_SPACING_IN_WIDTHS: f64 = 6.0;

/// The precomputed constants of one input of a [`GaussianGrid`].
#[derive(Clone, Copy, Debug, PartialEq)]
struct GridAxis {
    terms: usize,
    centers: [f64; MAX_TERMS],
    first_center: f64,
    /// 1/d, d the spacing of the centres.
    inv_spacing: f64,
    /// σ, the common width (z is divided by it, as the general path does: the anchor's
    /// membership is then the same bit for bit).
    width: f64,
    /// 2·δ with δ = d/σ, the spacing in widths.
    two_delta: f64,
    /// p = e^(−δ²).
    p: f64,
    /// q = e^(−2·δ²), the ratio between consecutive ratios of neighbouring memberships.
    q: f64,
}

/// A grid of Gaussians with equally spaced centres and one width on each input.
///
/// With z_j = (x − c_j)/σ, c_j = c_0 + j·d and δ = d/σ, neighbouring memberships have the
/// ratio μ_{j+1}/μ_j = e^(2·z_j·δ − δ²), and consecutive ratios differ by the constant
/// factor q = e^(−2·δ²). So from the nearest centre m, μ_m = e^(−z_m²) and E = e^(2·z_m·δ)
/// (two `exp`) give every other membership by multiplications, with p = e^(−δ²): upwards
/// by the ratios p·E, p·E·q, p·E·q², …, downwards by p/E, p·q/E, …. Starting at the
/// nearest centre keeps every ratio ≤ 1 inside the grid, so nothing overflows and the
/// memberships that matter carry the fewest roundings; the constants p and q are computed
/// once, when the rule base is compiled.
#[derive(Clone, Copy, Debug, PartialEq)]
struct GaussianGrid {
    axes: [GridAxis; MAX_INPUTS],
}

impl GridAxis {
    /// The axis if its terms are Gaussians of one width whose centres rise by equal steps
    /// (to a few ulp of the largest centre).
    fn detect(memberships: &[Membership]) -> Option<GridAxis> {
        let mut centers = [0.0; MAX_TERMS];
        let mut width = None;
        for (t, m) in memberships.iter().enumerate() {
            let Membership::Gaussian { center, width: w } = *m else {
                return None;
            };
            match width {
                None => width = Some(w),
                Some(first) if first == w => {}
                Some(_) => return None,
            }
            centers[t] = center;
        }
        let width = width?;
        let n = memberships.len();
        let c0 = centers[0];
        let spacing = if n > 1 {
            (centers[n - 1] - c0) / (n - 1) as f64
        } else {
            // One term: no neighbour, the recurrence is never used.
            width
        };
        if !(spacing > 0.0) {
            return None;
        }
        let scale = centers[..n].iter().fold(spacing, |a, c| a.max(c.abs()));
        let tolerance = 8.0 * f64::EPSILON * scale;
        for (j, c) in centers[..n].iter().enumerate() {
            if !((c - (c0 + j as f64 * spacing)).abs() <= tolerance) {
                return None;
            }
        }
        let delta = spacing / width;
        if !(delta <= GRID_MAX_SPACING_IN_WIDTHS) {
            return None;
        }
        Some(GridAxis {
            terms: n,
            centers,
            first_center: c0,
            inv_spacing: 1.0 / spacing,
            width,
            two_delta: 2.0 * delta,
            p: (-(delta * delta)).exp(),
            q: (-2.0 * delta * delta).exp(),
        })
    }

    /// The nearest centre m to `x` and z_m = (x − c_m)/σ. NaN gives m = 0 (`max` ignores
    /// it), ±∞ an end: the sums are then NaN or 0, fail the underflow test, and the
    /// general path decides.
    #[inline(always)]
    fn anchor(&self, x: f64) -> (usize, f64) {
        let m = ((x - self.first_center) * self.inv_spacing + 0.5)
            .max(0.0)
            .min((self.terms - 1) as f64) as usize;
        (m, (x - self.centers[m]) / self.width)
    }

    /// Every membership of the axis into `mu`, from the nearest centre `m`, its
    /// membership `top` = e^(−z_m²) and `e` = e^(2·z_m·δ); returns their sum.
    ///
    /// Branch-free in the state: both chains (upwards and downwards from m) are computed
    /// over the whole axis, and each membership picked by its distance from m.
    ///
    /// `n` is the axis's number of terms (passed in, so that a caller that knows it as a
    /// constant gets the loops unrolled).
    #[inline(always)]
    fn chains(&self, n: usize, m: usize, top: f64, e: f64, mu: &mut [f64; MAX_TERMS]) -> f64 {
        const MID: usize = MAX_TERMS - 1;
        // chains[MID + k] = μ_{m+k}, for k from −(n − 1) to n − 1.
        let mut chains = [0.0; 2 * MAX_TERMS - 1];
        chains[MID] = top;
        let (mut up, mut down) = (top, top);
        let (mut up_ratio, mut down_ratio) = (self.p * e, self.p / e);
        for k in 1..n {
            up *= up_ratio;
            down *= down_ratio;
            chains[MID + k] = up;
            chains[MID - k] = down;
            up_ratio *= self.q;
            down_ratio *= self.q;
        }
        // m < n ≤ MAX_TERMS: said again so that the indices below need no check.
        let m = m.min(MID);
        let mut sum = 0.0;
        for (j, mu) in mu[..n].iter_mut().enumerate() {
            *mu = chains[MID - m + j];
            sum += *mu;
        }
        sum
    }
}

impl FuzzyBasis {
    /// Compiles `spec`, which must have exactly `inputs` input variables.
    pub fn compile(spec: &BasisSpec, inputs: usize) -> Result<Self, BasisError> {
        let err = |at: String, message: String| BasisError { at, message };
        if spec.inputs.len() != inputs {
            return Err(err(
                "inputs".into(),
                format!(
                    "has {} input variables; this basis takes exactly {inputs}",
                    spec.inputs.len()
                ),
            ));
        }
        let placeholder = Membership::Gaussian {
            center: 0.0,
            width: 1.0,
        };
        let mut basis = FuzzyBasis {
            inputs,
            terms: [0; MAX_INPUTS],
            memberships: [[placeholder; MAX_TERMS]; MAX_INPUTS],
            rules: 0,
            antecedents: [[0; MAX_INPUTS]; MAX_RULES],
            grid: None,
            one_input: false,
            shared_sigmoids: None,
        };
        for (v, input) in spec.inputs.iter().enumerate() {
            if input.terms.is_empty() || input.terms.len() > MAX_TERMS {
                return Err(err(
                    format!("inputs[{v}].terms"),
                    format!("has {} terms; allowed 1 to {MAX_TERMS}", input.terms.len()),
                ));
            }
            for (t, term) in input.terms.iter().enumerate() {
                term.membership
                    .check()
                    .map_err(|m| err(format!("inputs[{v}].terms[{t}] ({})", term.name), m))?;
                if input.terms[..t].iter().any(|o| o.name == term.name) {
                    return Err(err(
                        format!("inputs[{v}].terms[{t}].name"),
                        format!(
                            "term name {:?} is used twice in input {:?}",
                            term.name, input.name
                        ),
                    ));
                }
                basis.memberships[v][t] = term.membership;
            }
            basis.terms[v] = input.terms.len();
        }
        match &spec.rules {
            Rules::Grid(word) => {
                if word != "grid" {
                    return Err(err(
                        "rules".into(),
                        format!("is {word:?}; allowed: \"grid\" or a list of rules, each a list of term names"),
                    ));
                }
                let count: usize = basis.terms[..inputs].iter().product();
                if count > MAX_RULES {
                    return Err(err(
                        "rules".into(),
                        format!("the grid has {count} rules; at most {MAX_RULES} allowed"),
                    ));
                }
                for r in 0..count {
                    let mut rest = r;
                    for v in (0..inputs).rev() {
                        basis.antecedents[r][v] = (rest % basis.terms[v]) as u8;
                        rest /= basis.terms[v];
                    }
                }
                basis.rules = count;
            }
            Rules::List(list) => {
                if list.is_empty() || list.len() > MAX_RULES {
                    return Err(err(
                        "rules".into(),
                        format!("has {} rules; allowed 1 to {MAX_RULES}", list.len()),
                    ));
                }
                for (r, rule) in list.iter().enumerate() {
                    if rule.len() != inputs {
                        return Err(err(
                            format!("rules[{r}]"),
                            format!(
                                "names {} terms; each rule names one term per input ({inputs})",
                                rule.len()
                            ),
                        ));
                    }
                    for (v, name) in rule.iter().enumerate() {
                        let input = &spec.inputs[v];
                        let t = input
                            .terms
                            .iter()
                            .position(|t| &t.name == name)
                            .ok_or_else(|| {
                                let known: Vec<&str> =
                                    input.terms.iter().map(|t| t.name.as_str()).collect();
                                err(
                                    format!("rules[{r}][{v}]"),
                                    format!(
                                        "term {name:?} is not a term of input {:?} (terms: {})",
                                        input.name,
                                        known.join(", ")
                                    ),
                                )
                            })?;
                        basis.antecedents[r][v] = t as u8;
                    }
                }
                basis.rules = list.len();
            }
        }
        basis.grid = basis.detect_grid();
        basis.one_input = basis.grid.is_none()
            && inputs == 1
            && basis.rules == basis.terms[0]
            && (0..basis.rules).all(|r| basis.antecedents[r][0] as usize == r);
        if basis.one_input {
            basis.shared_sigmoids = SharedSigmoids::detect(&basis.memberships[0][..basis.terms[0]]);
        }
        Ok(basis)
    }

    /// The fast path's constants if every rule of the full grid is there, in grid order,
    /// and every input is a [`GridAxis`].
    fn detect_grid(&self) -> Option<GaussianGrid> {
        let count: usize = self.terms[..self.inputs].iter().product();
        if self.rules != count || self.inputs == 0 {
            return None;
        }
        // Grid order: the first input outer, the last inner.
        for r in 0..count {
            let mut rest = r;
            for v in (0..self.inputs).rev() {
                if self.antecedents[r][v] as usize != rest % self.terms[v] {
                    return None;
                }
                rest /= self.terms[v];
            }
        }
        let placeholder = GridAxis {
            terms: 1,
            centers: [0.0; MAX_TERMS],
            first_center: 0.0,
            inv_spacing: 1.0,
            width: 1.0,
            two_delta: 0.0,
            p: 1.0,
            q: 1.0,
        };
        let mut axes = [placeholder; MAX_INPUTS];
        for v in 0..self.inputs {
            axes[v] = GridAxis::detect(&self.memberships[v][..self.terms[v]])?;
        }
        Some(GaussianGrid { axes })
    }

    /// Number of rules, the used length of the basis vector.
    pub fn rules(&self) -> usize {
        self.rules
    }

    /// Which path [`FuzzyBasis::evaluate`] takes for this rule base.
    pub fn path(&self) -> EvaluationPath {
        if self.grid.is_some() {
            EvaluationPath::GaussianGrid
        } else if self.one_input {
            EvaluationPath::OneInput
        } else {
            EvaluationPath::General
        }
    }

    /// Evaluates the normalised basis at `x` into `out` (entries past the rule count are
    /// zeroed), by the fast path where the rule base has its shape ([`FuzzyBasis::path`]).
    /// The two paths agree to a few ulp (the tests say how closely).
    #[inline]
    pub fn evaluate(
        &self,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
    ) -> BasisEval {
        out.as_mut_slice()[self.rules..].fill(0.0);
        self.evaluate_used(x, normalisation, out)
    }

    /// [`FuzzyBasis::evaluate`] without zeroing the entries past the rule count: only
    /// the first [`FuzzyBasis::rules`] entries of `out` are written (the rest keep what
    /// they held, zero in a vector this basis filled before). The same values, bit for
    /// bit; for the control law's own vectors, which nothing else writes.
    #[inline]
    pub fn evaluate_used(
        &self,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
    ) -> BasisEval {
        match &self.grid {
            // The paper's shape, 5 × 5: the same code with the sizes known, unrolled.
            Some(grid) if self.inputs == 2 && self.terms == [5, 5] => {
                self.evaluate_grid(grid, x, normalisation, out, 2, [5, 5])
            }
            Some(grid) => self.evaluate_grid(grid, x, normalisation, out, self.inputs, self.terms),
            // The paper's φ: three terms.
            None if self.one_input && self.rules == 3 => {
                self.evaluate_one_input(x, normalisation, out, 3)
            }
            None if self.one_input => self.evaluate_one_input(x, normalisation, out, self.rules),
            None => self.general_used(x, normalisation, out),
        }
    }

    /// The one-input path: each term's membership is its rule's strength; one reciprocal
    /// of the sum. `n`, the number of terms, is passed in so that a caller that knows it
    /// as a constant gets the loops unrolled. Writes only the used entries of `out`.
    #[inline(always)]
    fn evaluate_one_input(
        &self,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
        n: usize,
    ) -> BasisEval {
        let o = out.as_mut_slice();
        let mut sum = 0.0;
        if let Some(shared) = &self.shared_sigmoids {
            let e = (shared.steepness * x[0]).exp();
            for (t, (o, m)) in o[..n].iter_mut().zip(&self.memberships[0][..n]).enumerate() {
                *o = match shared.direction[t] {
                    -1 => 1.0 / (1.0 + shared.factor[t] * e),
                    1 => 1.0 / (1.0 + shared.factor[t] / e),
                    _ => m.value(x[0]),
                };
                sum += *o;
            }
        } else {
            for (o, m) in o[..n].iter_mut().zip(&self.memberships[0][..n]) {
                *o = m.value(x[0]);
                sum += *o;
            }
        }
        let underflow = !(sum >= SUM_UNDERFLOW);
        let scale = match normalisation {
            Normalisation::Offset(offset) => 1.0 / (sum + offset),
            Normalisation::Exact if !underflow => 1.0 / sum,
            Normalisation::Exact => return self.general_used(x, normalisation, out),
        };
        for o in &mut o[..n] {
            *o *= scale;
        }
        BasisEval { underflow }
    }

    /// The fast path: memberships per input, their outer product, and one reciprocal of
    /// the sum, which is the product of the per-input sums. `inputs` and `terms` are the
    /// basis's own, passed in so that a caller that knows them as constants gets the
    /// loops unrolled. Writes only the used entries of `out`.
    #[inline(always)]
    fn evaluate_grid(
        &self,
        grid: &GaussianGrid,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
        inputs: usize,
        terms: [usize; MAX_INPUTS],
    ) -> BasisEval {
        let mut mu = [[0.0; MAX_TERMS]; MAX_INPUTS];
        let [a0, a1] = &grid.axes;
        let (m0, z0) = a0.anchor(x[0]);
        // Both inputs' `exp` calls before any of their results is used: the processor
        // overlaps them.
        let sum = if inputs == 2 {
            let (m1, z1) = a1.anchor(x[1]);
            let top0 = (-(z0 * z0)).exp();
            let top1 = (-(z1 * z1)).exp();
            let e0 = (a0.two_delta * z0).exp();
            let e1 = (a1.two_delta * z1).exp();
            let [mu0, mu1] = &mut mu;
            a0.chains(terms[0], m0, top0, e0, mu0) * a1.chains(terms[1], m1, top1, e1, mu1)
        } else {
            let top0 = (-(z0 * z0)).exp();
            let e0 = (a0.two_delta * z0).exp();
            a0.chains(terms[0], m0, top0, e0, &mut mu[0])
        };
        let underflow = !(sum >= SUM_UNDERFLOW);
        let scale = match normalisation {
            Normalisation::Offset(offset) => 1.0 / (sum + offset),
            Normalisation::Exact if !underflow => 1.0 / sum,
            // The log domain, as the general path does it (the plain sum is 0/0 here).
            Normalisation::Exact => return self.general_used(x, normalisation, out),
        };
        let out = out.as_mut_slice();
        if inputs == 1 {
            for (o, m) in out.iter_mut().zip(&mu[0][..terms[0]]) {
                *o = m * scale;
            }
        } else {
            let inner = terms[1];
            for i in 0..terms[0] {
                let a = mu[0][i] * scale;
                let row = &mut out[i * inner..(i + 1) * inner];
                for (o, b) in row.iter_mut().zip(&mu[1][..inner]) {
                    *o = a * b;
                }
            }
        }
        BasisEval { underflow }
    }

    /// The general path, for any rule base: each membership on its own, each rule's
    /// strength from its antecedents, each divided by the normaliser. Public so that the
    /// fast path can be compared with it.
    pub fn evaluate_general(
        &self,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
    ) -> BasisEval {
        out.as_mut_slice()[self.rules..].fill(0.0);
        self.general_used(x, normalisation, out)
    }

    /// [`FuzzyBasis::evaluate_general`] on the used entries only (the rest of `out` as it
    /// was, but where no rule fires at all: then all of `out` is zero).
    fn general_used(
        &self,
        x: &[f64; MAX_INPUTS],
        normalisation: Normalisation,
        out: &mut Basis,
    ) -> BasisEval {
        let mut mu = [[0.0; MAX_TERMS]; MAX_INPUTS];
        for v in 0..self.inputs {
            for t in 0..self.terms[v] {
                mu[v][t] = self.memberships[v][t].value(x[v]);
            }
        }
        // Slice operations: nalgebra's generic iterators cost ~60 ns over 49 entries here.
        let out = out.as_mut_slice();
        let mut sum = 0.0;
        for r in 0..self.rules {
            let mut strength = 1.0;
            for v in 0..self.inputs {
                strength *= mu[v][self.antecedents[r][v] as usize];
            }
            out[r] = strength;
            sum += strength;
        }
        let underflow = !(sum >= SUM_UNDERFLOW);
        match normalisation {
            Normalisation::Offset(offset) => {
                let denominator = sum + offset;
                for o in &mut out[..self.rules] {
                    *o /= denominator;
                }
            }
            Normalisation::Exact if !underflow => {
                for o in &mut out[..self.rules] {
                    *o /= sum;
                }
            }
            Normalisation::Exact => self.softmax(x, out),
        }
        BasisEval { underflow }
    }

    /// The normalised strengths from log-strengths, shifted by their maximum before exp.
    fn softmax(&self, x: &[f64; MAX_INPUTS], out: &mut [f64]) {
        let mut log_mu = [[0.0; MAX_TERMS]; MAX_INPUTS];
        for v in 0..self.inputs {
            for t in 0..self.terms[v] {
                log_mu[v][t] = self.memberships[v][t].log_value(x[v]);
            }
        }
        let mut largest = f64::NEG_INFINITY;
        for r in 0..self.rules {
            let mut log_strength = 0.0;
            for v in 0..self.inputs {
                log_strength += log_mu[v][self.antecedents[r][v] as usize];
            }
            out[r] = log_strength;
            largest = largest.max(log_strength);
        }
        if !largest.is_finite() {
            // Only piecewise-linear terms can be exactly zero everywhere: no rule fires.
            out.fill(0.0);
            return;
        }
        let mut sum = 0.0;
        for r in 0..self.rules {
            out[r] = (out[r] - largest).exp();
            sum += out[r];
        }
        for r in 0..self.rules {
            out[r] /= sum;
        }
    }
}

fn gaussian_term(name: &str, center: f64, width: f64) -> Term {
    Term {
        name: name.into(),
        membership: Membership::Gaussian { center, width },
    }
}

/// The paper's ξ(x): five Gaussian sets on each of x1 and x2 (eqs. 32–36), 25 rules.
pub fn paper_state_basis() -> BasisSpec {
    use std::f64::consts::PI;
    let names = ["NB", "NS", "ZO", "PS", "PB"];
    let centers = [-PI / 6.0, -PI / 12.0, 0.0, PI / 12.0, PI / 6.0];
    let input = |name: &str| Input {
        name: name.into(),
        terms: names
            .iter()
            .zip(centers)
            .map(|(n, c)| gaussian_term(n, c, PI / 24.0))
            .collect(),
    };
    BasisSpec {
        inputs: vec![input("x1"), input("x2")],
        rules: Rules::Grid("grid".into()),
    }
}

/// The paper's φ(s): NB, ZO, PB on s (eqs. 37–39). `rising_pb` picks the evident intent
/// 1/(1+exp(−5(s−3))) over the printed 1/(1+exp(5(s−3))).
pub fn paper_switching_basis(rising_pb: bool) -> BasisSpec {
    BasisSpec {
        inputs: vec![Input {
            name: "s".into(),
            terms: vec![
                Term {
                    name: "NB".into(),
                    membership: Membership::Sigmoid {
                        center: -3.0,
                        slope: -5.0,
                    },
                },
                gaussian_term("ZO", 0.0, 1.0),
                Term {
                    name: "PB".into(),
                    membership: Membership::Sigmoid {
                        center: 3.0,
                        slope: if rising_pb { 5.0 } else { -5.0 },
                    },
                },
            ],
        }],
        rules: Rules::List(vec![
            vec!["NB".into()],
            vec!["ZO".into()],
            vec!["PB".into()],
        ]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn xi() -> FuzzyBasis {
        FuzzyBasis::compile(&paper_state_basis(), 2).unwrap()
    }
    fn phi(rising: bool) -> FuzzyBasis {
        FuzzyBasis::compile(&paper_switching_basis(rising), 1).unwrap()
    }

    #[test]
    fn grid_rule_index_is_five_i_plus_j() {
        let b = xi();
        assert_eq!(b.rules(), 25);
        assert_eq!(b.antecedents[5 * 3 + 1], [3, 1]);
        assert_eq!(b.antecedents[24], [4, 4]);
    }

    #[test]
    fn xi_at_origin_matches_hand_computation() {
        // At x = 0 the memberships on each axis are e^-16, e^-4, 1, e^-4, e^-16
        // (centers ±π/12 are two widths away, ±π/6 four).
        let m = [
            (-16.0f64).exp(),
            (-4.0f64).exp(),
            1.0,
            (-4.0f64).exp(),
            (-16.0f64).exp(),
        ];
        let total: f64 = m.iter().sum::<f64>().powi(2);
        let mut out = Basis::zeros();
        xi().evaluate(&[0.0, 0.0], Normalisation::Exact, &mut out);
        assert!((out[12] - 1.0 / total).abs() < 1e-15);
        assert!((out[5 + 3] - m[1] * m[3] / total).abs() < 1e-15);
        assert!((out.sum() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn book_offset_divides_by_sum_plus_offset() {
        let mut exact = Basis::zeros();
        let mut book = Basis::zeros();
        let b = xi();
        b.evaluate(&[0.05, -0.02], Normalisation::Exact, &mut exact);
        b.evaluate(&[0.05, -0.02], Normalisation::Offset(0.001), &mut book);
        let mut raw = Basis::zeros();
        b.evaluate(&[0.05, -0.02], Normalisation::Offset(0.0), &mut raw);
        let sum: f64 = (0..25)
            .map(|r| {
                let i = r / 5;
                let j = r % 5;
                b.memberships[0][i].value(0.05) * b.memberships[1][j].value(-0.02)
            })
            .sum();
        assert!((book.sum() - sum / (sum + 0.001)).abs() < 1e-14);
        assert_eq!(raw, exact);
    }

    #[test]
    fn phi_printed_pb_falls_and_rising_pb_rises() {
        let printed = phi(false);
        let rising = phi(true);
        let pb = |b: &FuzzyBasis, s: f64| {
            let mut o = Basis::zeros();
            b.evaluate(&[s, 0.0], Normalisation::Offset(0.0), &mut o);
            let m = b.memberships[0][2].value(s);
            let _ = o;
            m
        };
        assert!(pb(&printed, 10.0) < pb(&printed, -10.0));
        assert!(pb(&rising, 10.0) > pb(&rising, -10.0));
        // Hand value: NB(0) = 1/(1+e^15), ZO(0) = 1, printed PB(0) = 1/(1+e^-15).
        let mut o = Basis::zeros();
        printed.evaluate(&[0.0, 0.0], Normalisation::Exact, &mut o);
        let nb = 1.0 / (1.0 + 15f64.exp());
        let pbv = 1.0 / (1.0 + (-15f64).exp());
        let sum = nb + 1.0 + pbv;
        assert!((o[0] - nb / sum).abs() < 1e-16);
        assert!((o[1] - 1.0 / sum).abs() < 1e-15);
        assert!((o[2] - pbv / sum).abs() < 1e-15);
    }

    #[test]
    fn far_outside_the_sets_the_printed_sum_underflows_and_softmax_stays_defined() {
        let mut o = Basis::zeros();
        let eval = xi().evaluate(&[40.0 * PI, 0.0], Normalisation::Exact, &mut o);
        assert!(eval.underflow);
        assert!((o.sum() - 1.0).abs() < 1e-12);
        // The nearest set on x1 (PB, index 4) takes all the weight.
        assert!(o[4 * 5 + 2] > 0.5);
        // Large positive s: NB, ZO and the printed (falling) PB all underflow.
        let eval = phi(false).evaluate(&[200.0, 0.0], Normalisation::Exact, &mut o);
        assert!(eval.underflow);
        assert!((o.sum() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_rule_bases_are_refused() {
        let mut spec = paper_state_basis();
        spec.inputs[0].terms[1].membership = Membership::Gaussian {
            center: 0.0,
            width: 0.0,
        };
        let e = FuzzyBasis::compile(&spec, 2).unwrap_err();
        assert!(e.at.contains("inputs[0].terms[1]"), "{e}");
        let mut spec = paper_switching_basis(false);
        spec.rules = Rules::List(vec![]);
        assert!(FuzzyBasis::compile(&spec, 1).is_err());
        let mut spec = paper_switching_basis(false);
        spec.rules = Rules::List(vec![vec!["XX".into()]]);
        let e = FuzzyBasis::compile(&spec, 1).unwrap_err();
        assert!(e.message.contains("XX"), "{e}");
        assert!(FuzzyBasis::compile(&paper_state_basis(), 1).is_err());
    }

    #[test]
    fn triangular_and_trapezoidal_shapes() {
        let tri = Membership::Triangular {
            left: 0.0,
            peak: 1.0,
            right: 3.0,
        };
        assert_eq!(tri.value(0.5), 0.5);
        assert_eq!(tri.value(2.0), 0.5);
        assert_eq!(tri.value(4.0), 0.0);
        let trap = Membership::Trapezoidal {
            left: 0.0,
            left_top: 1.0,
            right_top: 2.0,
            right: 4.0,
        };
        assert_eq!(trap.value(1.5), 1.0);
        assert_eq!(trap.value(3.0), 0.5);
        assert_eq!(trap.value(-1.0), 0.0);
    }

    /// The proptest's bounds (module doc of the test: `disagreement`).
    const OF_TOP_TOL: f64 = 128.0;
    const OF_ENTRY_TOL: f64 = 16.0;

    /// A grid rule base of `n[v]` Gaussians on each input, centres c0 + j·d, width d/δ.
    fn grid_spec(n: &[usize], c0: &[f64], d: &[f64], delta: &[f64]) -> BasisSpec {
        BasisSpec {
            inputs: (0..n.len())
                .map(|v| Input {
                    name: format!("x{v}"),
                    terms: (0..n[v])
                        .map(|j| {
                            gaussian_term(
                                &format!("T{j}"),
                                c0[v] + j as f64 * d[v],
                                d[v] / delta[v],
                            )
                        })
                        .collect(),
                })
                .collect(),
            rules: Rules::Grid("grid".into()),
        }
    }

    /// How far the fast path is from the general one at `x`, as two worst cases over the
    /// used entries: the difference in units of f64::EPSILON times the largest entry, and
    /// the difference in units of f64::EPSILON times the entry itself and 1 + |ln μ_r|,
    /// μ_r the rule's raw strength (the rounding of the exponent, z², and of the
    /// recurrence's factors, all grow with it: this is the conditioning of e^(−z²)).
    fn disagreement(
        b: &FuzzyBasis,
        x: &[f64; 2],
        n: Normalisation,
    ) -> (f64, f64, BasisEval, BasisEval) {
        let mut fast = Basis::from_element(7.0);
        let mut general = Basis::from_element(7.0);
        let ef = b.evaluate(x, n, &mut fast);
        let eg = b.evaluate_general(x, n, &mut general);
        let top = general.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let mut of_top = 0.0f64;
        let mut of_entry = 0.0f64;
        for r in 0..MAX_RULES {
            let (f, g) = (fast[r], general[r]);
            if r >= b.rules() {
                assert_eq!((f, g), (0.0, 0.0), "entry {r} past the rules");
                continue;
            }
            let raw: f64 = (0..b.inputs)
                .map(|v| b.memberships[v][b.antecedents[r][v] as usize].value(x[v]))
                .product();
            let d = (f - g).abs();
            of_top = of_top.max(d / (f64::EPSILON * top));
            // Where the general path's raw strength or its entry is near the smallest
            // normal number, its roundings are absolute, not relative.
            let scale = g.abs() * (1.0 + raw.ln().abs());
            let normal = f64::MIN_POSITIVE / f64::EPSILON;
            if d > 0.0 && raw > normal && g.abs() > normal {
                of_entry = of_entry.max(d / (f64::EPSILON * scale));
            }
        }
        (of_top, of_entry, ef, eg)
    }

    #[test]
    fn the_paper_xi_takes_the_fast_path_and_other_shapes_the_general_one() {
        assert_eq!(xi().path(), EvaluationPath::GaussianGrid);
        assert_eq!(phi(true).path(), EvaluationPath::OneInput);
        assert_eq!(phi(false).path(), EvaluationPath::OneInput);
        assert!(phi(true).shared_sigmoids.is_some() && phi(false).shared_sigmoids.is_some());
        // One width differs.
        let mut spec = paper_state_basis();
        spec.inputs[1].terms[2].membership = Membership::Gaussian {
            center: 0.0,
            width: 0.2,
        };
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // Centres not equally spaced.
        let mut spec = paper_state_basis();
        spec.inputs[0].terms[1].membership = Membership::Gaussian {
            center: -0.25,
            width: PI / 24.0,
        };
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // Centres falling instead of rising.
        let mut spec = paper_state_basis();
        spec.inputs[0].terms.reverse();
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // A triangle among the Gaussians.
        let mut spec = paper_state_basis();
        spec.inputs[0].terms[4].membership = Membership::Triangular {
            left: 0.4,
            peak: 0.5,
            right: 0.6,
        };
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // Centres 7 widths apart: beyond the fast path's range.
        let spec = grid_spec(&[3, 3], &[0.0, 0.0], &[1.0, 1.0], &[7.0, 2.0]);
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // A rule list that is not the whole grid, and one that is the grid in another order.
        let mut spec = paper_state_basis();
        let names = ["NB", "NS", "ZO", "PS", "PB"];
        let grid: Vec<Vec<String>> = names
            .iter()
            .flat_map(|a| {
                names
                    .iter()
                    .map(move |b| vec![a.to_string(), b.to_string()])
            })
            .collect();
        spec.rules = Rules::List(grid[..24].to_vec());
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        let mut swapped = grid.clone();
        swapped.swap(0, 1);
        spec.rules = Rules::List(swapped);
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::General
        );
        // One input whose rules are not its terms in order: the general path.
        let mut one = paper_switching_basis(true);
        one.rules = Rules::List(vec![
            vec!["ZO".into()],
            vec!["NB".into()],
            vec!["PB".into()],
        ]);
        assert_eq!(
            FuzzyBasis::compile(&one, 1).unwrap().path(),
            EvaluationPath::General
        );
        one.rules = Rules::List(vec![vec!["NB".into()], vec!["ZO".into()]]);
        assert_eq!(
            FuzzyBasis::compile(&one, 1).unwrap().path(),
            EvaluationPath::General
        );
        // The whole grid written out as a list, in grid order, is a grid.
        spec.rules = Rules::List(grid);
        assert_eq!(
            FuzzyBasis::compile(&spec, 2).unwrap().path(),
            EvaluationPath::GaussianGrid
        );
        // One input of Gaussians with one-term-per-rule rules in order.
        let spec = BasisSpec {
            inputs: grid_spec(&[4], &[-1.0], &[0.5], &[1.5]).inputs,
            rules: Rules::List(vec![
                vec!["T0".into()],
                vec!["T1".into()],
                vec!["T2".into()],
                vec!["T3".into()],
            ]),
        };
        assert_eq!(
            FuzzyBasis::compile(&spec, 1).unwrap().path(),
            EvaluationPath::GaussianGrid
        );
    }

    #[test]
    fn where_the_sum_underflows_the_fast_path_gives_the_general_result_exactly() {
        let b = xi();
        for x in [
            [40.0 * PI, 0.0],
            [-1e6, 3.0],
            [f64::NAN, 0.0],
            [f64::INFINITY, 0.0],
            [0.0, f64::NEG_INFINITY],
        ] {
            for n in [Normalisation::Exact, Normalisation::Offset(0.001)] {
                let mut fast = Basis::from_element(7.0);
                let mut general = Basis::from_element(7.0);
                let ef = b.evaluate(&x, n, &mut fast);
                let eg = b.evaluate_general(&x, n, &mut general);
                assert!(ef.underflow && eg.underflow, "{x:?}");
                for r in 0..MAX_RULES {
                    assert!(
                        fast[r].to_bits() == general[r].to_bits()
                            || (fast[r].is_nan() && general[r].is_nan()),
                        "{x:?} {n:?} entry {r}: {} vs {}",
                        fast[r],
                        general[r]
                    );
                }
            }
        }
    }

    /// Over x1 ∈ [−1, 1] rad, x2 ∈ [−3, 3] rad/s (beyond every state of the profiles'
    /// runs), both normalisations.
    #[test]
    fn the_fast_path_agrees_with_the_general_one_on_the_paper_xi() {
        let b = xi();
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..=400 {
            for j in 0..=40 {
                let x = [-1.0 + 2.0 * i as f64 / 400.0, -3.0 + 6.0 * j as f64 / 40.0];
                for n in [Normalisation::Exact, Normalisation::Offset(0.001)] {
                    let (a, r, ef, eg) = disagreement(&b, &x, n);
                    assert_eq!(ef, eg);
                    worst = (worst.0.max(a), worst.1.max(r));
                }
            }
        }
        // Measured: 4.40 ε of the largest entry, 4.10 ε·(1 + |ln μ|) of each entry.
        assert!(worst.0 <= 8.0 && worst.1 <= 8.0, "{worst:?}");
    }

    /// The paper's φ (both PB readings) over s ∈ [−60, 60], far beyond any sliding
    /// variable of the profiles' runs, both normalisations: each entry within
    /// 2 ε·(2 + 5·(|s| + 3)) of the general path's (the rounding of either path's
    /// exponent, 5·(s ± 3) or 5·s, moves e^(…) by that much), or both below 1e-300.
    #[test]
    fn the_one_input_path_agrees_with_the_general_one_on_the_paper_phi() {
        let mut worst = 0.0f64;
        for rising in [true, false] {
            let b = phi(rising);
            for i in -6000..=6000 {
                let s = f64::from(i) * 0.01 + 1e-4;
                for n in [Normalisation::Exact, Normalisation::Offset(0.001)] {
                    let (mut fast, mut general) = (Basis::zeros(), Basis::zeros());
                    assert_eq!(
                        b.evaluate(&[s, 0.0], n, &mut fast),
                        b.evaluate_general(&[s, 0.0], n, &mut general)
                    );
                    for r in 0..3 {
                        let (f, g) = (fast[r], general[r]);
                        if f.abs().max(g.abs()) < 1e-300 {
                            continue;
                        }
                        let conditioning = 2.0 + 5.0 * (s.abs() + 3.0);
                        worst = worst.max((f - g).abs() / (f64::EPSILON * conditioning * g.abs()));
                    }
                }
            }
        }
        assert!(worst <= 2.0, "{worst} ε·(2 + 5·(|s| + 3))");
    }

    proptest! {
        #[test]
        fn fast_and_general_paths_agree_on_random_grids_and_states(
            n1 in 1usize..=7,
            n2 in 1usize..=7,
            // The first centre, in spacings from where it would centre the grid on 0.
            shift in prop::array::uniform2(-2.0f64..2.0),
            d in prop::array::uniform2(0.01f64..1.0),
            delta in prop::array::uniform2(0.2f64..6.0),
            // Where the state is along each input: 0 and 1 are one and a half spacings
            // before the first centre and after the last.
            at in prop::array::uniform2(0.0f64..1.0),
            offset in prop_oneof![Just(0.0), 0.0f64..0.01],
            one_input in any::<bool>(),
        ) {
            let n = if one_input { vec![n1] } else { vec![n1, n2] };
            let inputs = n.len();
            let c0 = [
                (shift[0] - (n1 as f64 - 1.0) / 2.0) * d[0],
                (shift[1] - (n2 as f64 - 1.0) / 2.0) * d[1],
            ];
            let b = FuzzyBasis::compile(&grid_spec(&n, &c0, &d, &delta), inputs).unwrap();
            prop_assert_eq!(b.path(), EvaluationPath::GaussianGrid);
            let along = |v: usize, nv: usize| c0[v] + (at[v] * (nv as f64 + 2.0) - 1.5) * d[v];
            let x = [along(0, n1), if one_input { 0.0 } else { along(1, n2) }];
            let norm = if offset > 0.0 { Normalisation::Offset(offset) } else { Normalisation::Exact };
            let (of_top, of_entry, ef, eg) = disagreement(&b, &x, norm);
            prop_assert_eq!(ef, eg);
            prop_assert!(of_top <= OF_TOP_TOL, "{} ε of the largest entry", of_top);
            prop_assert!(of_entry <= OF_ENTRY_TOL, "{} ε·(1 + |ln μ|) of the entry", of_entry);
        }

        /// The one-input path against the general one, on rule bases of 1 to 7 terms of
        /// every shape, in any order, and states across and beyond them, with the
        /// sigmoids' steepness shared (one `exp` for them) or not. Each entry within 2 ε
        /// of itself (the one reciprocal instead of a division per entry), and where
        /// sigmoids share their `exp`, within 8 ε·(2 + |slope|·(|x| + |c|)) at most over
        /// the sigmoids: that is how far the rounding of either exponent moves e^(…).
        #[test]
        fn the_one_input_path_agrees_with_the_general_one(
            shapes in prop::collection::vec((0u8..4, -5.0f64..5.0, 0.05f64..3.0), 1..=7),
            x in -12.0f64..12.0,
            offset in prop_oneof![Just(0.0), 0.0f64..0.01],
            shared in any::<bool>(),
        ) {
            let steepness = |w: f64| if shared { 1.0 / shapes[0].2 } else { 1.0 / w };
            let memberships: Vec<Membership> = shapes
                .iter()
                .enumerate()
                .map(|(t, &(kind, c, w))| match kind {
                    0 => Membership::Gaussian { center: c, width: w },
                    1 => Membership::Sigmoid { center: c, slope: if t % 2 == 0 { steepness(w) } else { -steepness(w) } },
                    2 => Membership::Triangular { left: c - w, peak: c, right: c + w },
                    _ => Membership::Trapezoidal { left: c - 2.0 * w, left_top: c - w, right_top: c + w, right: c + 2.0 * w },
                })
                .collect();
            let terms = memberships
                .iter()
                .enumerate()
                .map(|(t, &membership)| Term { name: format!("T{t}"), membership })
                .collect();
            let names: Vec<Vec<String>> = (0..shapes.len()).map(|t| vec![format!("T{t}")]).collect();
            let spec = BasisSpec {
                inputs: vec![Input { name: "s".into(), terms }],
                rules: Rules::List(names),
            };
            let b = FuzzyBasis::compile(&spec, 1).unwrap();
            // Equally spaced Gaussians of one width (one Gaussian alone, say) are a grid.
            prop_assume!(b.path() != EvaluationPath::GaussianGrid);
            prop_assert_eq!(b.path(), EvaluationPath::OneInput);
            let sigmoids = memberships.iter().filter(|m| matches!(m, Membership::Sigmoid { .. })).count();
            prop_assert_eq!(b.shared_sigmoids.is_some(), shared && sigmoids >= 2);
            let conditioning = memberships.iter().fold(2.0f64, |a, m| match *m {
                Membership::Sigmoid { center, slope } if b.shared_sigmoids.is_some() => {
                    a.max(2.0 + slope.abs() * (x.abs() + center.abs()))
                }
                _ => a,
            });
            let tolerance = if b.shared_sigmoids.is_some() { 8.0 * conditioning } else { 2.0 };
            let norm = if offset > 0.0 { Normalisation::Offset(offset) } else { Normalisation::Exact };
            let mut fast = Basis::from_element(7.0);
            let mut general = Basis::from_element(7.0);
            let ef = b.evaluate(&[x, 0.0], norm, &mut fast);
            let eg = b.evaluate_general(&[x, 0.0], norm, &mut general);
            prop_assert_eq!(ef, eg);
            for r in 0..MAX_RULES {
                let (f, g) = (fast[r], general[r]);
                // Below the normal range roundings are absolute.
                let close = (f - g).abs() <= tolerance * f64::EPSILON * g.abs()
                    || (f - g).abs() <= tolerance * f64::EPSILON * f64::MIN_POSITIVE;
                prop_assert!(close, "entry {}: {} against {} (tolerance {} ε)", r, f, g, tolerance);
            }
        }

        #[test]
        fn xi_sums_to_one_everywhere(x1 in -1e6f64..1e6, x2 in -1e6f64..1e6) {
            let mut o = Basis::zeros();
            xi().evaluate(&[x1, x2], Normalisation::Exact, &mut o);
            prop_assert!((o.sum() - 1.0).abs() < 1e-12);
            prop_assert!(o.iter().all(|v| *v >= 0.0 && v.is_finite()));
        }

        #[test]
        fn phi_sums_to_one_everywhere(s in -1e9f64..1e9, rising in any::<bool>()) {
            let mut o = Basis::zeros();
            phi(rising).evaluate(&[s, 0.0], Normalisation::Exact, &mut o);
            prop_assert!((o.sum() - 1.0).abs() < 1e-12);
        }

        #[test]
        fn book_normalisation_stays_below_one(x1 in -10f64..10.0, x2 in -10f64..10.0) {
            let mut o = Basis::zeros();
            xi().evaluate(&[x1, x2], Normalisation::Offset(0.001), &mut o);
            prop_assert!(o.sum() < 1.0 && o.sum() >= 0.0);
        }
    }
}
