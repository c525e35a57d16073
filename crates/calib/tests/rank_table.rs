//! Prints the rank table of docs/model.md (ignored: run with
//! `cargo test -p calib --test rank_table -- --ignored --nocapture`).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;
use calib::{analyze, pairs, presets, synthetic, Method};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
#[ignore]
fn print_rank_table() {
    let mut robots = vec![presets::youbot()];
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for n in 2..=7 {
        robots.push(synthetic::random_robot(&mut rng, n));
    }
    println!(
        "| robot | params 4r+3 | 4r−3 | {} |",
        Method::ALL.map(|m| m.name()).join(" | ")
    );
    println!("|---|---|---|{}", "---|".repeat(5));
    for r in &robots {
        let mut cells = Vec::new();
        for m in Method::ALL {
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let ps = pairs::generate(r, m, 10 * (4 * r.dof() + 3), &mut rng);
            let a = analyze(r, &ps);
            let fd_rank = common::rank_pivoted(&common::fd_jacobian(r, &ps, 1e-3), 1e-7);
            assert_eq!(a.rank, fd_rank);
            let s1 = a.singular_values[0];
            cells.push(format!(
                "{} ({:.0e} / {:.0e})",
                a.rank,
                a.smallest_kept.unwrap_or(0.0) / s1,
                a.largest_dropped.unwrap_or(0.0) / s1
            ));
        }
        println!(
            "| {} | {} | {} | {} |",
            r.name,
            4 * r.dof() + 3,
            4 * r.dof() - 3,
            cells.join(" | ")
        );
    }
    let r = presets::youbot();
    for m in Method::ALL {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let a = analyze(&r, &pairs::generate(&r, m, 230, &mut rng));
        println!("\nyouBot {} (rank {}): null directions", m.name(), a.rank);
        for d in &a.null_directions {
            println!("- {d}");
        }
    }
}
