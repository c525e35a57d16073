//! `pipeline compare`: two calibrations of one robot, tested against each other. Simulated
//! instrument sessions (`simulate --centres`), each pair the same true robot at other poses and
//! noise (`--true-robot`), on two robots (the youBot, and a UR-like arm with three parallel
//! axes): "no significant change" at the stated rate, and a joint axis moved is found and named.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::path::{Path, PathBuf};

use common::{centres_session, moved_axis as moved, read_json, run_fails, run_ok, run_quiet};

/// A centres session of `robot` (preset name) with `seed`'s poses and noise, its truth
/// `true_robot` if given, run; returns the output folder and the true robot's TOML.
fn session(dir: &Path, robot: &str, seed: u64, true_robot: Option<&str>) -> (PathBuf, String) {
    let truth = centres_session(&dir.join("session"), robot, 30, seed, true_robot);
    let out = dir.join("out");
    run_quiet(&dir.join("session"), &out);
    (out, truth)
}

fn compare_json(a: &Path, b: &Path) -> serde_json::Value {
    serde_json::from_str(&run_ok(&[
        "compare",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--json",
    ]))
    .unwrap()
}

/// For `pairs` seeds: A, then B (the same true robot) and B′ (its `joint` moved by `mm`) at
/// other poses and noise; returns (how many A–B said changed, how many A–B′ said changed with
/// `joint` first, explaining the change alone).
fn study(robot: &str, joint: &str, mm: f64, pairs: u64) -> (usize, usize) {
    let tmp = tempfile::tempdir().unwrap();
    let one = |i: u64| {
        let dir = tmp.path().join(i.to_string());
        let (a, truth) = session(&dir.join("a"), robot, 100 + i, None);
        let (b, _) = session(&dir.join("b"), robot, 500 + i, Some(&truth));
        let (b_moved, _) = session(
            &dir.join("m"),
            robot,
            500 + i,
            Some(&moved(&truth, joint, mm)),
        );
        let same = compare_json(&a, &b)["changed"] == true;
        let c = compare_json(&a, &b_moved);
        let found = c["changed"] == true
            && c["joints"][0]["joint"] == joint
            && c["joints"][0]["explains"] == true;
        (same, found)
    };
    // two workers: the pairs are independent
    let results: Vec<(bool, bool)> = std::thread::scope(|s| {
        let halves: Vec<_> = [0, 1]
            .into_iter()
            .map(|w| {
                s.spawn(move || {
                    (0..pairs)
                        .filter(|i| i % 2 == w)
                        .map(one)
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        halves.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let alarms = results.iter().filter(|r| r.0).count();
    let found = results.iter().filter(|r| r.1).count();
    eprintln!("{robot}: {alarms} of {pairs} unchanged pairs said changed; {joint} moved {mm} mm: found and named in {found}");
    (alarms, found)
}

/// The done-when of issue 28 on two robots: the same robot twice is "no significant change" in
/// at least 95 % of 40 seed pairs; a joint axis moved 0.05 mm (7–12 σ of what it changes, as
/// `compare` measures it between two sessions of the same poses and noise) is found and named
/// in at least 90 %. docs/model.md has the power at smaller moves.
#[test]
fn the_same_robot_twice_is_no_change_and_a_moved_axis_is_named() {
    for (robot, joint) in [("youbot", "a3"), ("ur-like", "elbow")] {
        let (alarms, found) = study(robot, joint, 0.05, 40);
        assert!(alarms <= 2, "{robot}: {alarms} false alarms of 40");
        assert!(found >= 36, "{robot}: {joint} found in {found} of 40");
    }
}

/// Writes `robot_id` and `date` (TOML values as written) into a session's session.toml, keeping
/// the rest as `simulate` wrote it.
fn identify_as(session: &Path, id: &str, date: &str) {
    let toml = session.join("session.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    let kept: String = text
        .lines()
        .filter(|l| !l.starts_with("robot_id =") && !l.starts_with("date ="))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&toml, format!("robot_id = \"{id}\"\ndate = {date}\n{kept}")).unwrap();
}

fn run_again(dir: &Path) -> PathBuf {
    let out = dir.join("out");
    run_quiet(&dir.join("session"), &out);
    out
}

#[test]
fn compare_says_who_and_when_and_refuses_what_it_cannot_compare() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir_a, dir_b) = (tmp.path().join("a"), tmp.path().join("b"));
    let (a, truth) = session(&dir_a, "youbot", 7, None);
    session(&dir_b, "youbot", 8, Some(&truth));
    // B named and dated in session.toml
    identify_as(&dir_b.join("session"), "cell3-youbot", "2026-12-01");
    let b = run_again(&dir_b);
    let ident = read_json(&b.join("identification.json"));
    assert_eq!(ident["robot_id"], "cell3-youbot");
    assert_eq!(ident["date"], "2026-12-01");
    assert_eq!(ident["estimate"]["covariance_source"], "jackknife");
    // A has the default id, the robot's name: another robot
    let said = run_fails(&["compare", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(
        said.contains("is robot `KUKA youBot arm`") && said.contains("is robot `cell3-youbot`"),
        "{said}"
    );
    // the same id on both: compared; the text says who, when, and the verdict
    identify_as(&dir_a.join("session"), "cell3-youbot", "2026-09-01");
    let a = run_again(&dir_a);
    let said = run_ok(&["compare", a.to_str().unwrap(), b.to_str().unwrap()]);
    let mut lines = said.lines();
    let first = lines.next().unwrap();
    assert!(
        first.starts_with("cell3-youbot: ")
            && first.contains("(2026-09-01) → ")
            && first.ends_with("(2026-12-01)"),
        "{said}"
    );
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("no significant change: χ² "),
        "{said}"
    );
    // not an output folder; an identification.json without `estimate` (an older pipeline)
    let said = run_fails(&["compare", a.to_str().unwrap(), tmp.path().to_str().unwrap()]);
    assert!(said.contains("identification.json: cannot read"), "{said}");
    let old = tmp.path().join("old");
    std::fs::create_dir_all(&old).unwrap();
    let mut json = read_json(&a.join("identification.json"));
    json.as_object_mut().unwrap().remove("estimate");
    std::fs::write(old.join("identification.json"), json.to_string()).unwrap();
    let said = run_fails(&["compare", old.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(
        said.contains("has no `estimate`")
            && said.contains("run `pipeline run` on its session again"),
        "{said}"
    );
    // without the jackknife (`jackknife_groups = 0`) the noise model's covariance is written;
    // 2 groups is no jackknife and an error naming the key
    let toml = dir_a.join("session/session.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    for (groups, source) in [("0", Some("sandwich")), ("2", None)] {
        std::fs::write(
            &toml,
            format!("{text}\n[identification]\njackknife_groups = {groups}\n"),
        )
        .unwrap();
        let out = tmp.path().join(format!("jk{groups}"));
        let session = dir_a.join("session");
        let args = [
            "run",
            session.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
        ];
        match source {
            Some(source) => {
                run_ok(&args);
                let ident = read_json(&out.join("identification.json"));
                assert_eq!(ident["estimate"]["covariance_source"], source);
            }
            None => {
                let said = run_fails(&args);
                assert!(
                    said.contains("identification.jackknife_groups") && said.contains("3..=1000"),
                    "{said}"
                );
            }
        }
    }
    std::fs::write(&toml, text).unwrap();
    // a date in the future, a date with a time, a robot_id with a slash: errors naming the key
    for (id, date, key, why) in [
        ("cell3-youbot", "2999-01-01", "date", "is in the future"),
        (
            "cell3-youbot",
            "2026-12-01T10:00:00",
            "date",
            "is not a day",
        ),
        (
            "cell3/youbot",
            "2026-12-01",
            "robot_id",
            "is not a robot's name",
        ),
    ] {
        identify_as(&dir_b.join("session"), id, date);
        let said = run_fails(&[
            "run",
            dir_b.join("session").to_str().unwrap(),
            "--out",
            tmp.path().join("x").to_str().unwrap(),
        ]);
        assert!(said.contains(key) && said.contains(why), "{date}: {said}");
    }
}
