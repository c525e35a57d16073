//! The distributions a test needs: the χ² and F survival functions (regularized incomplete
//! gamma and beta functions, Numerical Recipes' series and continued fractions) and the normal
//! tail, for p-values and their "σ" equivalents.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms: ~1e-15 relative).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Γ(x) Γ(1 − x) = π / sin(πx)
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

const EPS: f64 = 1e-16;
const TINY: f64 = 1e-300;
const MAX_TERMS: usize = 10_000;

/// The regularized upper incomplete gamma function `Q(a, x) = Γ(a, x) / Γ(a)`.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let front = (-x + a * x.ln() - ln_gamma(a)).exp();
    if x < a + 1.0 {
        // series of P(a, x)
        let (mut ap, mut sum) = (a, 1.0 / a);
        let mut del = sum;
        for _ in 0..MAX_TERMS {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * EPS {
                break;
            }
        }
        (1.0 - sum * front).max(0.0)
    } else {
        // continued fraction of Q(a, x) (modified Lentz)
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..MAX_TERMS {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < EPS {
                break;
            }
        }
        front * h
    }
}

/// `P(χ²_k > x)`.
pub fn chi2_sf(x: f64, k: f64) -> f64 {
    gamma_q(k / 2.0, x / 2.0)
}

/// `v`, or [`TINY`] where it is closer to zero (Lentz's guard against a zero denominator).
fn away_from_zero(v: f64) -> f64 {
    if v.abs() < TINY {
        TINY
    } else {
        v
    }
}

/// The continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..MAX_TERMS {
        let m = m as f64;
        let m2 = 2.0 * m;
        // the even step, then the odd one: each `d ← 1/(1 + a d)`, `c ← 1 + a/c`, `h ← h d c`
        let step = |aa: f64, c: &mut f64, d: &mut f64| {
            *d = away_from_zero(1.0 + aa * *d).recip();
            *c = away_from_zero(1.0 + aa / *c);
            *d * *c
        };
        h *= step(m * (b - m) * x / ((qam + m2) * (a + m2)), &mut c, &mut d);
        let del = step(
            -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)),
            &mut c,
            &mut d,
        );
        h *= del;
        if (del - 1.0).abs() < EPS {
            break;
        }
    }
    h
}

/// The regularized incomplete beta function `I_x(a, b)`.
pub fn beta_i(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// `P(F_{d1, d2} > f)`.
pub fn f_sf(f: f64, d1: f64, d2: f64) -> f64 {
    if f <= 0.0 {
        return 1.0;
    }
    beta_i(d2 / 2.0, d1 / 2.0, d2 / (d2 + d1 * f))
}

/// `erfc(x)` (Numerical Recipes' Chebyshev fit, relative error below 1.2e-7 everywhere).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// The "σ" of a two-sided p-value: `z` with `P(|N(0,1)| > z) = p` (to 1e-6; 40 for p below what
/// f64 holds).
pub fn sigma_of_p(p: f64) -> f64 {
    if p.is_nan() || p <= 0.0 {
        return 40.0;
    }
    if p >= 1.0 {
        return 0.0;
    }
    // P(|Z| > z) = erfc(z / √2), decreasing in z: bisection on its logarithm
    let target = p.ln();
    let (mut lo, mut hi) = (0.0_f64, 40.0_f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if erfc(mid / std::f64::consts::SQRT_2)
            .max(f64::MIN_POSITIVE)
            .ln()
            > target
        {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Simpson's rule of `f` over `[a, b]` with `n` (even) intervals: the independent check.
    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0
    }

    #[test]
    fn ln_gamma_matches_factorials_and_the_half() {
        let mut fact = 1.0_f64;
        for n in 1..30 {
            assert!((ln_gamma(n as f64) - fact.ln()).abs() < 1e-12, "{n}");
            fact *= n as f64;
        }
        let half = std::f64::consts::PI.sqrt().ln();
        assert!((ln_gamma(0.5) - half).abs() < 1e-13);
    }

    #[test]
    fn chi2_tail_is_the_integral_of_its_density() {
        for &k in &[1.0, 2.0, 3.0, 4.0, 7.0, 14.0, 17.0, 40.0] {
            let pdf = |x: f64| {
                if x <= 0.0 {
                    0.0
                } else {
                    ((k / 2.0 - 1.0) * x.ln() - x / 2.0 - (k / 2.0) * 2f64.ln() - ln_gamma(k / 2.0))
                        .exp()
                }
            };
            for &x in &[0.5, 2.0, k, 2.0 * k + 5.0, 4.0 * k + 20.0] {
                // the tail from x to far beyond, with a fine grid (k = 1 has an integrable pole at 0)
                let tail = simpson(pdf, x, x + 60.0 + 10.0 * k, 200_000);
                let sf = chi2_sf(x, k);
                assert!(
                    (sf - tail).abs() < 1e-9 + 1e-7 * tail,
                    "k {k} x {x}: {sf} vs {tail}"
                );
            }
        }
    }

    #[test]
    fn f_tail_is_the_integral_of_its_density() {
        for &(d1, d2) in &[(1.0, 10.0), (4.0, 30.0), (14.0, 50.0), (17.0, 200.0)] {
            let ln_b = ln_gamma(d1 / 2.0) + ln_gamma(d2 / 2.0) - ln_gamma((d1 + d2) / 2.0);
            let pdf = |x: f64| {
                if x <= 0.0 {
                    return 0.0;
                }
                ((d1 / 2.0) * (d1 * x).ln() + (d2 / 2.0) * d2.ln()
                    - ((d1 + d2) / 2.0) * (d1 * x + d2).ln()
                    - x.ln()
                    - ln_b)
                    .exp()
            };
            for &f in &[0.3, 1.0, 2.0, 5.0] {
                // the tail to 400 and the rest by the χ² limit is negligible for these d2
                let tail = simpson(pdf, f, 400.0, 400_000);
                let sf = f_sf(f, d1, d2);
                assert!(
                    (sf - tail).abs() < 1e-6,
                    "F({d1}, {d2}) > {f}: {sf} vs {tail}"
                );
            }
        }
        // F(d1, ∞) is χ²_d1 / d1
        assert!((f_sf(2.0, 5.0, 1e9) - chi2_sf(10.0, 5.0)).abs() < 1e-6);
    }

    #[test]
    fn sigma_of_p_inverts_the_normal_tail() {
        let normal_two_sided = |z: f64| {
            simpson(|t| (-t * t / 2.0).exp(), z, z + 40.0, 200_000) * 2.0
                / (2.0 * std::f64::consts::PI).sqrt()
        };
        for &z in &[0.5, 1.0, 1.96, 3.0, 5.0, 8.0] {
            let p = normal_two_sided(z);
            assert!(
                (sigma_of_p(p) - z).abs() < 1e-4 * z.max(1.0),
                "{z}: {}",
                sigma_of_p(p)
            );
        }
        assert_eq!(sigma_of_p(1.0), 0.0);
        assert_eq!(sigma_of_p(0.0), 40.0);
    }
}
