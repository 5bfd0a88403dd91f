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
        Ok(basis)
    }

    /// Number of rules, the used length of the basis vector.
    pub fn rules(&self) -> usize {
        self.rules
    }

    /// Evaluates the normalised basis at `x` into `out` (entries past the rule count are zeroed).
    pub fn evaluate(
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
        // A slice fill is a memset; nalgebra's `fill` walks a generic iterator, ~60 ns here.
        out.as_mut_slice().fill(0.0);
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
                for r in 0..self.rules {
                    out[r] /= denominator;
                }
            }
            Normalisation::Exact if !underflow => {
                for r in 0..self.rules {
                    out[r] /= sum;
                }
            }
            Normalisation::Exact => self.softmax(x, out),
        }
        BasisEval { underflow }
    }

    /// The normalised strengths from log-strengths, shifted by their maximum before exp.
    fn softmax(&self, x: &[f64; MAX_INPUTS], out: &mut Basis) {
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

    proptest! {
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
