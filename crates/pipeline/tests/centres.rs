//! Issue 10: centres measured by other instruments (centres.csv), frames (instrument stations,
//! fixture placements, scanner stations as `scans/<frame>/`), and the real TALOS motion-capture
//! session built by `pipeline import-mocap` from ../shared at run time (skips, saying so, when
//! the shared data are absent).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use std::fmt::Write as _;
use std::path::Path;

use calib::synthetic::{perturbed, random_config};
use calib::{presets, Robot};
use common::{read_json, run_ok, shared_dir, str_column};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Distance RMS (mm) of `model` against `truth` over pairs of fresh configurations: what a user
/// gets from the calibrated model on poses it never saw.
fn held_out_error(model: &Robot, truth: &Robot, seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let configs: Vec<Vec<f64>> = (0..60).map(|_| random_config(&mut rng, truth)).collect();
    let mut ss = 0.0;
    let mut n = 0;
    for a in 0..configs.len() {
        for b in a + 1..configs.len() {
            let d = |r: &Robot| (r.tool_point(&configs[b]) - r.tool_point(&configs[a])).norm();
            ss += (d(model) - d(truth)).powi(2);
            n += 1;
        }
    }
    (ss / n as f64).sqrt()
}

/// The reference identification: calib on the given centres directly (every pair within a frame
/// and a marker), without the pipeline.
fn reference(nominal: &Robot, scans: &[calib::ScanCentre]) -> Robot {
    let pairs: Vec<(usize, usize)> = (0..scans.len())
        .flat_map(|a| (a + 1..scans.len()).map(move |b| (a, b)))
        .filter(|&(a, b)| scans[a].frame == scans[b].frame && scans[a].marker == scans[b].marker)
        .collect();
    calib::calibrate(nominal, scans, &pairs, &calib::CalibrateOptions::default())
        .unwrap()
        .robot
}

/// `pipeline run` of a centres session written to `dir`; the output folder and identification.json.
fn run_centres(
    dir: &Path,
    nominal: &Robot,
    ids: &[String],
    theta: &[Vec<f64>],
    centres: &str,
) -> (std::path::PathBuf, serde_json::Value) {
    write_session(dir, nominal, &joints_csv(nominal, ids, theta), centres, "");
    let out = dir.with_extension("out");
    let said = run_ok(&["run", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    eprintln!("{said}");
    let ident = read_json(&out.join("identification.json"));
    (out, ident)
}

fn calibrated(out: &Path) -> Robot {
    Robot::from_toml_str(&std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap())
        .unwrap()
}

/// A random rigid motion: an instrument station's pose in the robot's frame.
fn station(rng: &mut ChaCha8Rng) -> (Rotation3<f64>, Vector3<f64>) {
    let axis = calib::synthetic::random_unit(rng);
    let r = Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(axis),
        rng.random_range(0.2..3.0),
    );
    let t = Vector3::new(
        rng.random_range(-2000.0..2000.0),
        rng.random_range(-2000.0..2000.0),
        rng.random_range(500.0..1500.0),
    );
    (r, t)
}

/// A simulated instrument session: the true robot, commanded configurations (joint noise of
/// 0.003° between commanded and reached), and the reached centres in the robot's frame.
struct Sim {
    truth: Robot,
    theta: Vec<Vec<f64>>,
    reached_centres: Vec<Vector3<f64>>,
}

fn sim(n: usize, seed: u64) -> Sim {
    let nominal = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = perturbed(&mut rng, &nominal, 2e-3, 1.0);
    let jn = Normal::new(0.0, 0.003f64.to_radians()).unwrap();
    let mut theta = Vec::new();
    let mut centres = Vec::new();
    for _ in 0..n {
        let t = random_config(&mut rng, &nominal);
        let reached: Vec<f64> = t.iter().map(|x| x + jn.sample(&mut rng)).collect();
        centres.push(truth.tool_point(&reached));
        theta.push(t);
    }
    Sim {
        truth,
        theta,
        reached_centres: centres,
    }
}

fn write_session(dir: &Path, robot: &Robot, joints: &str, centres: &str, extra: &str) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("robot.toml"), robot.to_toml_string()).unwrap();
    std::fs::write(dir.join("joints.csv"), joints).unwrap();
    std::fs::write(dir.join("centres.csv"), centres).unwrap();
    std::fs::write(
        dir.join("session.toml"),
        format!("robot = \"robot.toml\"\njoints = \"joints.csv\"\njoint_unit = \"rad\"\ncentres = \"centres.csv\"\ncentres_unit = \"m\"\n{extra}"),
    )
    .unwrap();
}

fn joints_csv(robot: &Robot, ids: &[String], theta: &[Vec<f64>]) -> String {
    let mut s = format!("scan,{}\n", robot.joint_names().join(","));
    for (id, t) in ids.iter().zip(theta) {
        let _ = writeln!(
            s,
            "{id},{}",
            t.iter()
                .map(|v| format!("{v:.15}"))
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    s
}

#[test]
fn centres_in_two_stations_give_the_accuracy_of_one_and_bad_rows_are_named() {
    let n = 40;
    let s = sim(n, 7);
    let nominal = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(70);
    let cn = Normal::new(0.0, 0.02).unwrap();
    let ids: Vec<String> = (1..=n).map(|i| format!("p{i}")).collect();
    // the same measurements (instrument noise 0.02 mm) seen from one station, or the first half
    // from station A and the second from station B
    let noise: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            )
        })
        .collect();
    let (ra, ta) = station(&mut rng);
    let (rb, tb) = station(&mut rng);
    let mut one = String::from("scan,x,y,z,sigma\n");
    let mut two = String::from("scan,frame,marker,x,y,z,sigma\n");
    for i in 0..n {
        let c = s.reached_centres[i];
        // instrument_from_robot: x_instrument = Rᵀ (x_robot − t), in metres
        let at = |r: &Rotation3<f64>, t: &Vector3<f64>| (r.inverse() * (c - t) + noise[i]) / 1000.0;
        let p = at(&ra, &ta);
        let _ = writeln!(one, "{},{:.9},{:.9},{:.9},0.00002", ids[i], p.x, p.y, p.z);
        let (frame, q) = if i < n / 2 {
            ("A", at(&ra, &ta))
        } else {
            ("B", at(&rb, &tb))
        };
        let _ = writeln!(
            two,
            "{},{frame},,{:.9},{:.9},{:.9},0.00002",
            ids[i], q.x, q.y, q.z
        );
    }
    // rows a lab really has (lines 42–45): a typo, a row with no joints row, a second row of a
    // scan already measured (line 6), a marker that is not the tool
    two.push_str(
        "p41,A,,0.1,abc,0.2,\nghost,A,,0.1,0.2,0.3,\np5,B,,0.1,0.2,0.3,\np6,A,smr2,0.1,0.2,0.3,\n",
    );
    let tmp = tempfile::tempdir().unwrap();
    let mut joint_ids = ids.clone();
    joint_ids.push("p41".into());
    let mut joint_theta = s.theta.clone();
    joint_theta.push(s.theta[0].iter().map(|v| v * 0.5).collect());
    let joints = joints_csv(&nominal, &joint_ids, &joint_theta);
    let (d1, d2) = (tmp.path().join("one"), tmp.path().join("two"));
    // the one-station session has no row for p41: its joints row is flagged as unmeasured
    write_session(&d1, &nominal, &joints, &one, "");
    write_session(&d2, &nominal, &joints, &two, "");
    let (o1, o2) = (tmp.path().join("o1"), tmp.path().join("o2"));
    common::run_quiet(&d1, &o1);
    common::run_quiet(&d2, &o2);

    // the bad rows: each flagged with the file, the line and the column or the reason
    let status = str_column(&o2.join("markers.parquet"), "status");
    let scan = str_column(&o2.join("markers.parquet"), "scan");
    let source = str_column(&o2.join("markers.parquet"), "source");
    let frame = str_column(&o2.join("markers.parquet"), "frame");
    let row = |id: &str| -> Vec<String> {
        (0..scan.len())
            .filter(|&i| scan[i].as_deref() == Some(id))
            .map(|i| status[i].clone().unwrap())
            .collect()
    };
    assert_eq!(
        row("p41"),
        ["centres.csv line 42, column y: \"abc\" is not a number"]
    );
    assert!(
        row("ghost")[0].starts_with("no joints row"),
        "{:?}",
        row("ghost")
    );
    assert_eq!(
        row("p5"),
        ["duplicate row: centres.csv lines 6, 44 give scan p5 marker tool"; 2]
    );
    let p6 = row("p6");
    assert_eq!(p6[0], "ok");
    assert_eq!(
        p6[1],
        "centres.csv line 45, column marker: \"smr2\" is not a marker of the robot (it has tool)"
    );
    assert_eq!(row("p1"), ["ok"]);
    assert!(source.iter().all(|s| s.as_deref() == Some("centres")));
    let first = scan
        .iter()
        .position(|s| s.as_deref() == Some("p1"))
        .unwrap();
    let last = scan
        .iter()
        .position(|s| s.as_deref() == Some("p40"))
        .unwrap();
    assert_eq!(
        (frame[first].as_deref(), frame[last].as_deref()),
        (Some("A"), Some("B"))
    );
    let ident2 = read_json(&o2.join("identification.json"));
    assert_eq!(
        ident2["scans"]["used"].as_u64().unwrap() as usize,
        n - 1,
        "all but p5"
    );
    let one_status = str_column(&o1.join("markers.parquet"), "status");
    assert!(
        one_status.iter().any(|s| s.as_deref().unwrap().starts_with("no scan file: joints.csv line 42 names it but scans/ has no p41.ply and centres.csv has no row for it")),
        "{one_status:?}"
    );

    let report = std::fs::read_to_string(o2.join("report.html")).unwrap();
    assert!(
        report.contains("2 frames (instrument stations or fixture placements)"),
        "the report names the frames"
    );
    // distances never join the two stations
    let fa = str_column(&o2.join("distances.parquet"), "frame");
    let sa = str_column(&o2.join("distances.parquet"), "scan_a");
    let sb = str_column(&o2.join("distances.parquet"), "scan_b");
    let frame_of =
        |id: &str| frame[scan.iter().position(|s| s.as_deref() == Some(id)).unwrap()].clone();
    for i in 0..fa.len() {
        assert_eq!(frame_of(sa[i].as_deref().unwrap()), fa[i]);
        assert_eq!(frame_of(sb[i].as_deref().unwrap()), fa[i]);
    }

    // accuracy on poses never seen: two stations as good as one, within noise, and both far
    // better than the nominal
    let e_nominal = held_out_error(&nominal, &s.truth, 1);
    let e1 = held_out_error(&calibrated(&o1), &s.truth, 1);
    let e2 = held_out_error(&calibrated(&o2), &s.truth, 1);
    eprintln!("held-out distance RMS: nominal {e_nominal:.4} mm, one station {e1:.4} mm, two stations {e2:.4} mm");
    assert!(
        e1 < e_nominal / 10.0 && e2 < e_nominal / 10.0,
        "{e_nominal} {e1} {e2}"
    );
    assert!(e2 < 1.5 * e1, "two stations {e2} mm vs one {e1} mm");
    // the reference: calib on the exact reached centres, one frame (the instrument adds noise only)
    let scans: Vec<calib::ScanCentre> = (0..n)
        .map(|i| calib::ScanCentre {
            theta: s.theta[i].clone(),
            centre: s.reached_centres[i] + noise[i],
            covariance: nalgebra::Matrix3::identity() * 4e-4,
            frame: 0,
            marker: 0,
        })
        .collect();
    let e_ref = held_out_error(&reference(&nominal, &scans), &s.truth, 1);
    eprintln!("reference (calib on the centres in the robot frame): {e_ref:.4} mm");
    assert!(
        e1 <= 1.2 * e_ref,
        "one station through the pipeline {e1} vs reference {e_ref}"
    );
}

/// Numerical inverse kinematics of the marker position (Levenberg–Marquardt, finite-difference
/// Jacobian) from `start`; `None` when it does not converge within the joint limits.
fn reach(robot: &Robot, target: &Vector3<f64>, start: &[f64]) -> Option<Vec<f64>> {
    let mut q = start.to_vec();
    let mut lambda = 1e-2;
    for _ in 0..200 {
        let e = target - robot.tool_point(&q);
        if e.norm() < 1e-9 {
            let ok = robot
                .joints
                .iter()
                .zip(&q)
                .all(|(j, v)| j.limits.is_none_or(|(lo, hi)| *v >= lo && *v <= hi));
            return ok.then_some(q);
        }
        let n = q.len();
        let mut jac = nalgebra::DMatrix::zeros(3, n);
        for k in 0..n {
            let mut qp = q.clone();
            qp[k] += 1e-7;
            let d = (robot.tool_point(&qp) - robot.tool_point(&q)) / 1e-7;
            jac.set_column(k, &d);
        }
        let jt = jac.transpose();
        let a = &jt * &jac + nalgebra::DMatrix::identity(n, n) * lambda;
        let step = a
            .lu()
            .solve(&(&jt * nalgebra::DVector::from_column_slice(e.as_slice())))?;
        let trial: Vec<f64> = q.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
        if (target - robot.tool_point(&trial)).norm() < e.norm() {
            q = trial;
            lambda = (lambda * 0.3).max(1e-9);
        } else {
            lambda *= 10.0;
        }
    }
    None
}

/// A plate with four sockets 80 mm apart, put down in three places (poses unknown); in each the
/// robot presses its ball into every socket from three different arm postures. Each pose: its id,
/// commanded joint values, the ball's true centre in the base frame, its placement and socket.
struct Fixture {
    nominal: Robot,
    truth: Robot,
    ids: Vec<String>,
    theta: Vec<Vec<f64>>,
    reached_centres: Vec<Vector3<f64>>,
    frames: Vec<usize>,
    socket: Vec<Vector3<f64>>,
}

fn socket_fixture(seed: u64) -> Fixture {
    let nominal = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = perturbed(&mut rng, &nominal, 2e-3, 1.0);
    let sockets = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(80.0, 0.0, 0.0),
        Vector3::new(0.0, 80.0, 0.0),
        Vector3::new(80.0, 80.0, 0.0),
    ];
    let jn = Normal::new(0.0, 0.003f64.to_radians()).unwrap();
    let (mut ids, mut theta, mut reached_centres, mut frames, mut socket) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut placement = 0;
    while placement < 3 {
        let home = random_config(&mut rng, &nominal);
        let origin = truth.tool_point(&home);
        let (r, _) = station(&mut rng);
        let mut rows = Vec::new();
        'sockets: for (k, s) in sockets.iter().enumerate() {
            let target = origin + r * s;
            let mut found = 0;
            for _ in 0..40 {
                let start: Vec<f64> = home
                    .iter()
                    .map(|v| v + rng.random_range(-0.4..0.4))
                    .collect();
                // the pose the robot reaches (commanded + joint noise) puts the ball in the socket
                if let Some(q) = reach(&truth, &target, &start) {
                    let commanded: Vec<f64> = q.iter().map(|v| v - jn.sample(&mut rng)).collect();
                    rows.push((k, commanded, target));
                    found += 1;
                    if found == 3 {
                        continue 'sockets;
                    }
                }
            }
            break;
        }
        if rows.len() < 12 {
            continue; // this placement is not reachable three ways: put the plate elsewhere
        }
        for (k, commanded, target) in rows {
            ids.push(format!("f{placement}s{k}_{}", ids.len()));
            theta.push(commanded);
            reached_centres.push(target);
            frames.push(placement);
            socket.push(sockets[k]);
        }
        placement += 1;
    }
    Fixture {
        nominal,
        truth,
        ids,
        theta,
        reached_centres,
        frames,
        socket,
    }
}

impl Fixture {
    /// centres.csv: the socket positions in metres, each placement its own frame (`frames`) or
    /// all in one frame
    fn centres_csv(&self, frames: bool) -> String {
        let mut centres = String::from("scan,frame,x,y,z\n");
        for (i, id) in self.ids.iter().enumerate() {
            let s = self.socket[i] / 1000.0;
            let frame = if frames {
                format!("plate{}", self.frames[i])
            } else {
                "plate".to_string()
            };
            let _ = writeln!(centres, "{id},{frame},{},{},{}", s.x, s.y, s.z);
        }
        centres
    }
}

#[test]
fn a_fixture_of_sockets_in_several_placements_calibrates_without_any_instrument() {
    let fixture = socket_fixture(11);
    let centres = fixture.centres_csv(true);
    let Fixture {
        nominal,
        truth,
        ids,
        theta,
        reached_centres,
        frames,
        ..
    } = fixture;
    let n = ids.len();
    let tmp = tempfile::tempdir().unwrap();
    let (out, ident) = run_centres(
        &tmp.path().join("fixture"),
        &nominal,
        &ids,
        &theta,
        &centres,
    );
    assert_eq!(ident["scans"]["used"].as_u64().unwrap() as usize, n);
    // references: calib on the exact positions of the same poses, per placement (what the
    // fixture gives, computed without the pipeline), and in one common frame (what a tracker
    // seeing every pose would give: the information a fixture does not have)
    let reference_in = |common: bool| {
        let scans: Vec<calib::ScanCentre> = (0..n)
            .map(|i| calib::ScanCentre {
                theta: theta[i].clone(),
                centre: reached_centres[i],
                covariance: nalgebra::Matrix3::zeros(),
                frame: if common { 0 } else { frames[i] },
                marker: 0,
            })
            .collect();
        reference(&nominal, &scans)
    };
    let e_nominal = held_out_error(&nominal, &truth, 2);
    let e_fixture = held_out_error(&calibrated(&out), &truth, 2);
    let e_ref = held_out_error(&reference_in(false), &truth, 2);
    let e_common = held_out_error(&reference_in(true), &truth, 2);
    eprintln!("fixture, {n} poses in 3 placements: held-out distance RMS nominal {e_nominal:.4} mm, fixture {e_fixture:.4} mm, reference per placement {e_ref:.4} mm, with a common frame {e_common:.4} mm");
    assert_eq!(ident["accuracy"]["improved"], true);
    assert!(
        e_fixture < e_nominal / 5.0,
        "{e_fixture} vs nominal {e_nominal}"
    );
    // a measured distance of zero (one socket from two poses) has no direction of its own: the
    // noise model still sees the poses' scatter (it once predicted 0 mm here)
    let acc = &ident["accuracy"];
    let q = acc["predicted_rms"].as_f64().unwrap() / acc["calibrated_rms"].as_f64().unwrap();
    assert!((0.5..=2.0).contains(&q), "{acc}");
    assert!(e_fixture <= 1.2 * e_ref, "{e_fixture} vs reference {e_ref}");
}

/// Issue 44: the fixture's placements all in the instrument's one frame, with pairs.csv listing
/// the pairs within each placement. The placements that pairs.csv joins are what may be
/// compared, so the run scores the same left-out pairs, and reports the same accuracy and the same
/// model, as the placements given as frames. Before, the folds scored pairs across placements
/// (distances that mean nothing: 277–447 mm on real sessions).
#[test]
fn placements_that_pairs_csv_joins_in_one_frame_calibrate_as_frames_do() {
    let fx = socket_fixture(12);
    let tmp = tempfile::tempdir().unwrap();
    let (out_frames, frames) = run_centres(
        &tmp.path().join("frames"),
        &fx.nominal,
        &fx.ids,
        &fx.theta,
        &fx.centres_csv(true),
    );
    let dir = tmp.path().join("listed");
    write_session(
        &dir,
        &fx.nominal,
        &joints_csv(&fx.nominal, &fx.ids, &fx.theta),
        &fx.centres_csv(false),
        "[measurement]\npairs = \"pairs.csv\"\n",
    );
    let mut pairs = String::from("scan_a,scan_b\n");
    for a in 0..fx.ids.len() {
        for b in a + 1..fx.ids.len() {
            if fx.frames[a] == fx.frames[b] {
                let _ = writeln!(pairs, "{},{}", fx.ids[a], fx.ids[b]);
            }
        }
    }
    std::fs::write(dir.join("pairs.csv"), pairs).unwrap();
    let out = dir.with_extension("out");
    let said = run_ok(&["run", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    eprintln!("{said}");
    let listed = read_json(&out.join("identification.json"));
    let (a, b) = (&frames["accuracy"], &listed["accuracy"]);
    for key in ["nominal_rms", "calibrated_rms", "predicted_rms"] {
        let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-6 * x.abs().max(1e-9),
            "{key}: frames {a} against pairs.csv {b}"
        );
    }
    for key in ["pairs", "folds", "improved", "status"] {
        assert_eq!(a[key], b[key], "{key}: frames {a} against pairs.csv {b}");
    }
    assert_eq!(b["status"], "ok");
    assert_eq!(b["improved"], true);
    // both leave the placements out whole, and the gain holds there
    assert_eq!(frames["group_check"]["kind"], "frames");
    assert_eq!(listed["group_check"]["kind"], "placements");
    assert_eq!(listed["group_check"]["holds"], true);
    assert_eq!(listed["group_check"]["groups"], 3);
    let (e_frames, e_listed) = (
        held_out_error(&calibrated(&out_frames), &fx.truth, 3),
        held_out_error(&calibrated(&out), &fx.truth, 3),
    );
    assert!(
        (e_frames - e_listed).abs() <= 1e-6 * e_frames,
        "held-out {e_frames} against {e_listed}"
    );
    assert!(e_listed < held_out_error(&fx.nominal, &fx.truth, 3) / 5.0);
}

/// Issue 44, the guard: centres written in cm where session.toml says mm. Every distance is a
/// tenth of what the robot moves, so the nominal errs by nine tenths of every distance, and no
/// model may be chosen on such numbers. The run marks the accuracy a defect (identification.json,
/// stdout, stderr even with --quiet, the report), writes the nominal, and exits 0. The same
/// centres in their own unit calibrate.
#[test]
fn centres_in_the_wrong_unit_are_a_defect_that_keeps_the_nominal() {
    let s = sim(24, 7);
    let nominal = presets::youbot();
    let ids: Vec<String> = (0..24).map(|i| format!("p{i}")).collect();
    let mut centres = String::from("scan,x,y,z\n");
    for (id, c) in ids.iter().zip(&s.reached_centres) {
        let _ = writeln!(centres, "{id},{},{},{}", c.x / 10.0, c.y / 10.0, c.z / 10.0);
    }
    let tmp = tempfile::tempdir().unwrap();
    let session = |name: &str, unit: &str| {
        let dir = tmp.path().join(name);
        write_session(
            &dir,
            &nominal,
            &joints_csv(&nominal, &ids, &s.theta),
            &centres,
            "",
        );
        let toml = std::fs::read_to_string(dir.join("session.toml")).unwrap();
        std::fs::write(
            dir.join("session.toml"),
            toml.replace(
                "centres_unit = \"m\"",
                &format!("centres_unit = \"{unit}\""),
            ),
        )
        .unwrap();
        let out = dir.with_extension("out");
        (dir, out)
    };
    let (dir, out) = session("wrong", "mm");
    let run = common::bin()
        .args([
            "run",
            dir.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
        ])
        .output()
        .unwrap();
    assert!(run.status.success(), "{run:?}");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.starts_with("warning: ") && stderr.contains("the nominal robot was kept"),
        "{stderr}"
    );
    let said = run_ok(&["run", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(said.contains("DEFECT: "), "{said}");
    let a = &read_json(&out.join("identification.json"))["accuracy"];
    assert_eq!(a["status"], "defect", "{a}");
    assert_eq!(a["improved"], false, "{a}");
    assert!(
        a["defect"].as_str().unwrap().contains("of the distance"),
        "{a}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
        nominal.to_toml_string()
    );
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("Defect: the cross-validation contradicts itself"));
    // the same centres in their own unit: no defect, and calibrated
    let (dir, out) = session("right", "cm");
    run_ok(&["run", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let a = &read_json(&out.join("identification.json"))["accuracy"];
    assert_eq!(a["status"], "ok", "{a}");
    assert_eq!(a["improved"], true, "{a}");
}

#[test]
fn talos_motion_capture_session_runs_and_reports_nominal_vs_calibrated() {
    let data = shared_dir().join("data/real/figaroh-talos-mocap");
    let table = data.join("qualisys_2022-03-15-1354_left_static_postures.csv");
    if !table.is_file() {
        eprintln!(
            "skipped: {} absent (a clone of the project alone; CI has it)",
            table.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("talos");
    // the documented command (README, docs/session-format.md)
    let said = run_ok(&[
        "import-mocap",
        table.to_str().unwrap(),
        "--robot",
        data.join("talos_full_v2.urdf").to_str().unwrap(),
        "--base-link",
        "base_link",
        "--tip-link",
        "arm_left_7_link",
        "--marker=-60,2,-71.6",
        "--body",
        "endeffector",
        "--reference",
        "waist",
        "--id-column",
        "plateau",
        "--out",
        session.to_str().unwrap(),
    ]);
    assert!(
        said.starts_with("wrote 56 postures (0 incomplete"),
        "{said}"
    );
    let out = tmp.path().join("out");
    let stdout = run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    eprintln!("{stdout}");
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["scans"]["used"], 56);
    let acc = &ident["accuracy"];
    let (nominal, calibrated_rms, predicted) = (
        acc["nominal_rms"].as_f64().unwrap(),
        acc["calibrated_rms"].as_f64().unwrap(),
        acc["predicted_rms"].as_f64().unwrap(),
    );
    // SOURCE.md: the nominal's pair-distance RMS over all 1540 pairs is 8.20 mm; the
    // cross-validated one is over the left-out pairs only
    assert!((6.0..11.0).contains(&nominal), "{nominal}");
    assert!(acc["improved"] == true && calibrated_rms < nominal, "{acc}");
    // the URDF's masses load the joints: geometry + joint compliance under gravity is chosen
    // (issue 25: ≤ 0.85 mm cross-validated, from 1.14 for the geometry alone)
    let compliance = &ident["compliance"];
    eprintln!("TALOS families: {}", compliance["families"]);
    assert_eq!(compliance["family"], "geometry+compliance", "{compliance}");
    assert!(calibrated_rms <= 0.85, "{acc}");
    let geometry = compliance["families"][1]["cv_rms"].as_f64().unwrap();
    assert!(calibrated_rms < geometry, "{compliance}");
    assert!(std::fs::read_to_string(out.join("calibrated_robot.toml"))
        .unwrap()
        .contains("[[compliance]]"));
    // a DH table cannot carry it, and the export says so
    let said = run_ok(&["export", out.to_str().unwrap(), "--mdh"]);
    assert!(said.contains("is not in a DH table"), "{said}");
    assert!(
        (1.0 / 1.5..=1.5).contains(&(predicted / calibrated_rms)),
        "{acc}"
    );
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    let mm = |x: f64| format!("{x:.3}");
    assert!(
        report.contains(&format!(
            "Nominal {} mm, calibrated {} mm",
            mm(nominal),
            mm(calibrated_rms)
        )),
        "the report shows nominal vs calibrated cross-validated RMS"
    );
    assert!(str_column(&out.join("markers.parquet"), "frame")
        .iter()
        .all(|f| f.as_deref() == Some("waist")));
    // and on a quarter of the postures held out of everything, the result is not worse
    let toml = std::fs::read_to_string(session.join("session.toml")).unwrap();
    std::fs::write(
        session.join("session.toml"),
        format!("{toml}\n[measurement]\nvalidation = 0.25\n"),
    )
    .unwrap();
    let out2 = tmp.path().join("out2");
    run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "-q",
    ]);
    let v = &read_json(&out2.join("identification.json"))["validation"];
    let (before, after) = (
        v["before"]["rms"].as_f64().unwrap(),
        v["after"]["rms"].as_f64().unwrap(),
    );
    eprintln!("TALOS, 14 postures held out: {before:.3} → {after:.3} mm");
    assert!(after < before, "{after} vs {before}");
    // postures no fit saw, split otherwise than the folds: compliance predicts them better than
    // the geometry alone does
    std::fs::write(
        session.join("session.toml"),
        format!("{toml}\n[measurement]\nvalidation = 0.25\n\n[gravity]\ncompliance = \"off\"\n"),
    )
    .unwrap();
    let out_geometry = tmp.path().join("out_geometry");
    run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out_geometry.to_str().unwrap(),
        "-q",
    ]);
    let g = read_json(&out_geometry.join("identification.json"));
    let geometry_after = g["validation"]["after"]["rms"].as_f64().unwrap();
    eprintln!("TALOS, the same 14 postures, geometry alone: {geometry_after:.3} mm");
    assert!(g.get("compliance").is_none(), "compliance off");
    assert!(
        after < geometry_after,
        "{after} vs geometry {geometry_after}"
    );
    // positions (the motion capture stays put): as good, and the waist frame found
    std::fs::write(
        session.join("session.toml"),
        format!("{toml}\n[measurement]\nobservations = \"positions\"\n"),
    )
    .unwrap();
    let out3 = tmp.path().join("out3");
    let said = run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out3.to_str().unwrap(),
    ]);
    let pident = read_json(&out3.join("identification.json"));
    let pacc = &pident["accuracy"];
    let p_rms = pacc["calibrated_rms"].as_f64().unwrap();
    eprintln!("TALOS as positions: {pacc} against distances {calibrated_rms:.4} mm");
    assert!(pacc["improved"] == true, "{pacc}");
    assert!(
        p_rms < 1.2 * calibrated_rms,
        "{p_rms} vs distances {calibrated_rms}"
    );
    let waist = &pident["frames"]["waist"];
    assert_eq!(waist["scans"], 56, "{waist}");
    let sigma: Vec<f64> = waist["sigma_translation_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(sigma.iter().all(|s| *s > 0.0 && *s < 10.0), "{waist}");
    assert!(said.contains("frame waist: the robot's base at"), "{said}");
    assert_eq!(pident["alternative"]["observations"], "distances");
}

#[test]
fn scans_split_into_two_scanner_stations_give_the_accuracy_of_one() {
    let tmp = tempfile::tempdir().unwrap();
    let one = common::simulate(tmp.path(), 24, 5, &[]);
    let truth_json = read_json(&tmp.path().join("truth.json"));
    let truth = Robot::from_toml_str(truth_json["true_robot_toml"].as_str().unwrap()).unwrap();
    // the same scans, the second half taken after the scanner was turned about its optical
    // centre (so that it still looks at the marker): scans/A as they are, scans/B rotated
    let two = tmp.path().join("two");
    common::copy_dir(&one, &two);
    std::fs::remove_dir_all(two.join("scans")).unwrap();
    let turn = Rotation3::from_euler_angles(0.3, -0.5, 1.1);
    let mut ids: Vec<String> = std::fs::read_dir(one.join("scans"))
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    ids.sort();
    for (k, id) in ids.iter().enumerate() {
        let from = one.join(format!("scans/{id}.ply"));
        let station = if k < ids.len() / 2 { "A" } else { "B" };
        std::fs::create_dir_all(two.join("scans").join(station)).unwrap();
        let to = two.join(format!("scans/{station}/{id}.ply"));
        if station == "A" {
            std::fs::copy(&from, &to).unwrap();
        } else {
            common::rewrite_ply(&from, &to, |points| {
                points.iter().map(|p| turn * p).collect()
            });
        }
    }
    let (o1, o2) = (tmp.path().join("o1"), tmp.path().join("o2"));
    common::run_quiet(&one, &o1);
    common::run_quiet(&two, &o2);
    let frames = str_column(&o2.join("markers.parquet"), "frame");
    assert_eq!(
        frames.iter().filter(|f| f.as_deref() == Some("A")).count(),
        12
    );
    assert_eq!(
        frames.iter().filter(|f| f.as_deref() == Some("B")).count(),
        12
    );
    let pair_frames = str_column(&o2.join("distances.parquet"), "frame");
    assert_eq!(
        pair_frames.len(),
        2 * 66,
        "all pairs within each station, none across"
    );
    let e_nominal = held_out_error(&presets::youbot(), &truth, 3);
    let e1 = held_out_error(&calibrated(&o1), &truth, 3);
    let e2 = held_out_error(&calibrated(&o2), &truth, 3);
    eprintln!("scanner stations: held-out distance RMS nominal {e_nominal:.4} mm, one station {e1:.4} mm, two stations {e2:.4} mm");
    assert!(e2 < 1.5 * e1, "two stations {e2} vs one {e1}");
    assert!(e2 < e_nominal / 10.0);
}

/// The UR-like arm with three tracker reflectors on the flange: the tool point and two more
/// (robot.toml `[[markers]]`), 60 mm and 64 mm from it.
fn tracker_robot() -> Robot {
    let mut nominal = presets::ur_like();
    nominal.markers = vec![
        calib::robot::Marker {
            name: "smr2".into(),
            point: nominal.tool + Vector3::new(60.0, 0.0, 10.0),
        },
        calib::robot::Marker {
            name: "smr3".into(),
            point: nominal.tool + Vector3::new(0.0, -50.0, 40.0),
        },
    ];
    nominal
}

/// A laser tracker with three reflectors on the flange (robot.toml `[[markers]]`), every pose
/// measuring all three: identified through the pipeline as well as calib on the same centres.
#[test]
fn a_three_marker_tracker_session_matches_the_reference_on_its_centres() {
    let nominal = tracker_robot();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
    let jn = Normal::new(0.0, 0.0015f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.01).unwrap();
    let (r, t) = station(&mut rng);
    let names = nominal.marker_names();
    let mut ids = Vec::new();
    let mut theta = Vec::new();
    let mut scans = Vec::new();
    let mut csv = String::from("scan,marker,x,y,z\n");
    for i in 0..24 {
        let q = random_config(&mut rng, &nominal);
        let reached: Vec<f64> = q.iter().map(|v| v + jn.sample(&mut rng)).collect();
        let id = format!("{}", i + 1);
        for (m, name) in names.iter().enumerate() {
            let noise = Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            );
            let c = truth.marker_at(&reached, m) + noise;
            let p = (r.inverse() * (c - t)) / 1000.0;
            let _ = writeln!(csv, "{id},{name},{:.9},{:.9},{:.9}", p.x, p.y, p.z);
            scans.push(calib::ScanCentre {
                theta: q.clone(),
                centre: c,
                covariance: nalgebra::Matrix3::zeros(),
                frame: 0,
                marker: m,
            });
        }
        ids.push(id);
        theta.push(q);
    }
    let tmp = tempfile::tempdir().unwrap();
    let (out, ident) = run_centres(&tmp.path().join("tracker"), &nominal, &ids, &theta, &csv);
    assert_eq!(ident["scans"]["used"].as_u64().unwrap(), 72);
    assert_eq!(
        ident["scans"]["poses"].as_u64().unwrap(),
        24,
        "72 rows, 24 poses"
    );
    assert_eq!(
        ident["parameters"].as_u64().unwrap() as usize,
        calib::model::n_params(&nominal)
    );
    let markers = str_column(&out.join("distances.parquet"), "marker");
    for name in &names {
        let n = markers
            .iter()
            .filter(|m| m.as_deref() == Some(name.as_str()))
            .count();
        assert_eq!(n, 276, "{name}: all pairs of its 24 positions");
    }
    let written = calibrated(&out);
    assert_eq!(written.marker_names(), names);
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report
        .contains("Distance error by frame (instrument station, fixture placement) and marker"));
    assert!(
        report.contains("<td class=\"code\">smr3</td>"),
        "a row per marker"
    );
    let e_nominal = held_out_error(&nominal, &truth, 4);
    let e = held_out_error(&written, &truth, 4);
    let e_ref = held_out_error(&reference(&nominal, &scans), &truth, 4);
    eprintln!("three-marker tracker session: held-out (tool) RMS nominal {e_nominal:.4} mm, pipeline {e:.4} mm, reference {e_ref:.4} mm");
    assert!(e <= 1.2 * e_ref, "{e} vs {e_ref}");
    assert!(e < e_nominal / 10.0);
}

/// Issue 10, `pipeline plan` for an instrument with several markers and stations: a three-
/// reflector tracker session planned in two stations (`--frames 2`), measured at the planned
/// configurations with the tracker moved between the stations, and run. The plan names the
/// stations and the markers; the run pairs within each station; the accuracy the plan expected
/// is what the run's cross-validation finds, within 1.5×.
#[test]
fn a_tracker_session_planned_in_two_stations_runs_as_planned() {
    let nominal = tracker_robot();
    let tmp = tempfile::tempdir().unwrap();
    let robot_path = tmp.path().join("tracker.toml");
    std::fs::write(&robot_path, nominal.to_toml_string()).unwrap();
    let plan_path = tmp.path().join("plan.csv");
    let said = run_ok(&[
        "plan",
        robot_path.to_str().unwrap(),
        "--scans",
        "20",
        "--candidates",
        "80",
        "--frames",
        "2",
        "--noise",
        "0.01",
        "--joint-noise-deg",
        "0.0015",
        "--out",
        plan_path.to_str().unwrap(),
    ]);
    eprintln!("{said}");
    assert!(
        said.contains("station s1: scans s1-0001 … s1-0010 (10 scans"),
        "{said}"
    );
    assert!(
        said.contains("station s2: scans s2-0011 … s2-0020 (10 scans"),
        "{said}"
    );
    assert!(
        said.contains("each configuration measures 3 marker points: tool, smr2, smr3"),
        "{said}"
    );
    let expected: f64 = said
        .split("expected validation distance RMS after calibration: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .expect("the plan's expected RMS");
    let plan = std::fs::read_to_string(&plan_path).unwrap();
    let mut ids = Vec::new();
    let mut theta = Vec::new();
    for line in plan.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        ids.push(f[0].to_string());
        theta.push(
            f[1..]
                .iter()
                .map(|v| v.parse::<f64>().unwrap().to_radians())
                .collect::<Vec<f64>>(),
        );
    }
    // the tracker at two stations, 0.01 mm noise, 0.0015° joint repeatability
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
    let stations = [station(&mut rng), station(&mut rng)];
    let jn = Normal::new(0.0, 0.0015f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.01).unwrap();
    let mut csv = String::from("scan,frame,marker,x,y,z\n");
    for (id, q) in ids.iter().zip(&theta) {
        let frame = id.split('-').next().unwrap();
        let (r, t) = stations[usize::from(frame == "s2")];
        let reached: Vec<f64> = q.iter().map(|v| v + jn.sample(&mut rng)).collect();
        for (m, name) in nominal.marker_names().iter().enumerate() {
            let noise = Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            );
            let p = (r.inverse() * (truth.marker_at(&reached, m) + noise - t)) / 1000.0;
            let _ = writeln!(csv, "{id},{frame},{name},{:.9},{:.9},{:.9}", p.x, p.y, p.z);
        }
    }
    let dir = tmp.path().join("planned");
    write_session(
        &dir,
        &nominal,
        &joints_csv(&nominal, &ids, &theta),
        &csv,
        "",
    );
    let out = dir.with_extension("out");
    run_ok(&[
        "run",
        dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let ident = read_json(&out.join("identification.json"));
    // every marker's pairs within each station: 3 × 2 × C(10, 2)
    let frames = str_column(&out.join("distances.parquet"), "frame");
    assert_eq!(frames.len(), 3 * 2 * 45);
    assert_eq!(
        frames.iter().filter(|f| f.as_deref() == Some("s1")).count(),
        3 * 45
    );
    let achieved = ident["accuracy"]["calibrated_rms"].as_f64().unwrap();
    let held_out = held_out_error(&calibrated(&out), &truth, 6);
    eprintln!("planned in two stations: expected {expected:.4} mm, cross-validated {achieved:.4} mm, held-out (tool) against the truth {held_out:.4} mm, nominal {:.4} mm", ident["accuracy"]["nominal_rms"]);
    assert_eq!(ident["accuracy"]["improved"], true);
    let ratio = expected / achieved;
    assert!(
        (1.0 / 1.5..=1.5).contains(&ratio),
        "plan expected {expected} mm, the run found {achieved} mm"
    );
}

/// joints.csv's optional last column `group` (issue 25: poses that predict each other): the
/// cross-validation leaves each group out whole (every scan of a group in one fold, where the
/// same session without the column spreads them over the folds), identification.json and the
/// report say how many groups; a row that leaves the field off has no group; `group` anywhere
/// but last is the header's error.
#[test]
fn a_group_column_keeps_its_poses_in_one_fold() {
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("s");
    common::centres_session(&session, "youbot", 30, 5, None);
    let joints = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    let (header, rows) = joints.split_once('\n').unwrap();
    let rows: Vec<&str> = rows.lines().filter(|l| !l.is_empty()).collect();
    let scans: Vec<String> = rows
        .iter()
        .map(|r| r.split(',').next().unwrap().to_owned())
        .collect();
    let out_plain = tmp.path().join("plain");
    common::run_quiet(&session, &out_plain);

    // groups of five consecutive poses; the last row leaves the field off
    let mut grouped = format!("{header},group\n");
    for (i, r) in rows.iter().enumerate() {
        if i + 1 == rows.len() {
            let _ = writeln!(grouped, "{r}");
        } else {
            let _ = writeln!(grouped, "{r},sweep {}", i / 5);
        }
    }
    std::fs::write(session.join("joints.csv"), &grouped).unwrap();
    let out = tmp.path().join("grouped");
    common::run_quiet(&session, &out);
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["fold_groups"], 6);
    let fold = |ident: &serde_json::Value, s: &str| ident["folds"][s].as_u64();
    let plain = read_json(&out_plain.join("identification.json"));
    assert!(plain.get("fold_groups").is_none());
    let mut spread = 0;
    for g in 0..6 {
        // (the last row has no group)
        let members = &scans[5 * g..(5 * g + 5).min(scans.len() - 1)];
        let folds: std::collections::BTreeSet<Option<u64>> =
            members.iter().map(|s| fold(&ident, s)).collect();
        assert_eq!(folds.len(), 1, "group {g}: folds {folds:?}");
        let plain_folds: std::collections::BTreeSet<Option<u64>> =
            members.iter().map(|s| fold(&plain, s)).collect();
        spread += usize::from(plain_folds.len() > 1);
    }
    assert!(
        spread >= 5,
        "without the column the groups' poses are spread over folds ({spread} of 6)"
    );
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("its 6 groups each left out whole"));

    // `group` anywhere but last
    let (first, rest) = header.split_once(',').unwrap();
    let bad = format!("{first},group,{rest}\n");
    std::fs::write(session.join("joints.csv"), bad + &rows.join("\n")).unwrap();
    let err = common::run_fails(&common::run_args(&session, &tmp.path().join("bad")));
    assert!(
        err.contains("joints.csv") && err.contains("header") && err.contains(",group"),
        "{err}"
    );
}
