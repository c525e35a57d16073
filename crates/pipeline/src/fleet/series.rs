//! Each identifiable combination of a robot over time: the combinations of its first session
//! (identification.json `estimate.identifiable`, unit vectors in scaled coordinates) as the
//! common basis, each later session's unshrunk deviation projected on it with the σ of its own
//! covariance. A session that does not determine a combination (it reaches into that session's
//! null space) has no point for it: its value there would be the solver's choice, not data.
use crate::identification::Identification;

/// A combination's value in each session that determines it.
#[derive(Debug, Clone, PartialEq)]
pub struct CombinationSeries {
    /// `c3: +0.71·a2 t ε +0.70·a3 t ε` (its two largest terms; t a translation along, r a
    /// rotation about)
    pub label: String,
    /// (day number, session, value in mm (scaled coordinates), σ)
    pub points: Vec<(i64, String, f64, f64)>,
}

/// How much of a unit vector must lie in a session's identifiable span for its value to count.
const IN_SPAN: f64 = 0.98;

/// The series of `sessions` (day, session, identification), in time order; empty when no
/// session has an `estimate`.
pub fn combination_series(sessions: &[(i64, &str, &Identification)]) -> Vec<CombinationSeries> {
    let estimates: Vec<(i64, &str, calib::compare::Estimate)> = sessions
        .iter()
        .filter_map(|&(d, s, i)| i.compare_estimate().map(|e| (d, s, e)))
        .collect();
    let Some((_, _, reference)) = estimates.first() else {
        return Vec::new();
    };
    let basis: Vec<Vec<f64>> = reference
        .identifiable
        .iter()
        .filter_map(|u| {
            let n = u.iter().map(|x| x * x).sum::<f64>().sqrt();
            (n > 0.0).then(|| u.iter().map(|x| x / n).collect())
        })
        .collect();
    let mut series: Vec<CombinationSeries> = basis
        .iter()
        .enumerate()
        .map(|(k, u)| CombinationSeries {
            label: label(k, u, &reference.names),
            points: Vec::new(),
        })
        .collect();
    for (day, session, e) in &estimates {
        let same = e.names == reference.names
            && e.scales
                .iter()
                .zip(&reference.scales)
                .all(|(a, b)| (a - b).abs() <= 1e-9 * b.abs().max(1.0));
        if !same {
            continue;
        }
        let p = e.names.len();
        let z: Vec<f64> = (0..p).map(|i| e.deviation[i] / e.scales[i]).collect();
        for (k, u) in basis.iter().enumerate() {
            let covered: f64 = e
                .identifiable
                .iter()
                .map(|v| {
                    let n2 = v.iter().map(|x| x * x).sum::<f64>();
                    let d = v.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
                    if n2 > 0.0 {
                        d * d / n2
                    } else {
                        0.0
                    }
                })
                .sum();
            if covered < IN_SPAN {
                continue;
            }
            let value: f64 = u.iter().zip(&z).map(|(a, b)| a * b).sum();
            let mut var = 0.0;
            for i in 0..p {
                for j in 0..p {
                    var += u[i] * u[j] * e.covariance[(i, j)] / (e.scales[i] * e.scales[j]);
                }
            }
            series[k]
                .points
                .push((*day, (*session).to_owned(), value, var.max(0.0).sqrt()));
        }
    }
    series
}

/// A parameter's name in a figure's few characters: `a3 t ε` for `a3 translation along ε`,
/// `a3 r σ` for `a3 rotation about σ`.
fn short(name: &str) -> String {
    name.replace("translation along ", "t ")
        .replace("rotation about ", "r ")
}

fn label(k: usize, u: &[f64], names: &[String]) -> String {
    let mut terms: Vec<(usize, f64)> = u.iter().copied().enumerate().collect();
    terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    let shown: Vec<String> = terms
        .iter()
        .take(2)
        .filter(|(_, w)| w.abs() >= 0.05)
        .map(|(i, w)| format!("{w:+.2}·{}", short(&names[*i])))
        .collect();
    format!("c{}: {}", k + 1, shown.join(" "))
}
